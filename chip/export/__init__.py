"""Deployment exports of trained policies, each one ONNX graph with its metadata: ``onnx`` (a Stage-I expert;
the shared metadata and writer) and ``skill_token`` (a Stage-III π_φ or the Stage-II prior with the frozen
decoder). Sits above ``chip.policies``; nothing in ``chip`` imports it."""
