"""The resumable GPU pipeline runner's logic: the committed manifest, the plan of next steps, packed states.

``scripts/gpu/pipeline.py`` drives it (``run`` on a GPU host inside a time budget, ``unpack`` here, ``plan``
anywhere). It launches the stages as subprocesses (``scripts/train.py`` / ``scripts/eval.py``) and never imports
them: a stage that crashes or is killed leaves the runner able to save what the stage wrote.
"""
