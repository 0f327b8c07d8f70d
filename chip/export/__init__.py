"""Deployment exports of trained policies (``onnx``: a Stage-I expert as one ONNX graph with its metadata).
Sits above ``chip.policies``; nothing in ``chip`` imports it."""
