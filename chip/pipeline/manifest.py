"""``checkpoints/MANIFEST.json``: one record per committed artefact (an expert, the Stage-II model, a task,
a baseline: ``baseline/tokenhsi-<task>``, ``baseline/maskedmimic``).

Schema (version 1)::

    {"schema_version": 1,
     "artefacts": {"stage1/hsi": {"stage": 1, "name": "hsi",
                                  "files": {"policy": "checkpoints/hsi/policy.pt", "eval": ..., "state": ...},
                                  "iterations": 1052, "gpu_seconds": 780.0, "at_goal": false,
                                  "eval": {"success_rate": 0.87, "mpjpe_m": 0.039, "num_clips": 30, ...},
                                  "runs": [{"commit", "device", "command", "started", "gpu_seconds",
                                            "iterations_from", "iterations_to"}, ...]}}}

``files`` are relative to the repository root; ``state`` (a compact resumable training state) is present only
while the artefact is unfinished. Written atomically; an unknown schema version is refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from chip.utils.checkpoint import atomic_write_text

MANIFEST_SCHEMA_VERSION = 1
MANIFEST_FILE = "MANIFEST.json"


class ManifestError(ValueError):
    """The manifest file is unreadable or has an unknown schema; the message names the file and field."""


@dataclass
class Manifest:
    artefacts: dict[str, dict] = field(default_factory=dict)  # key "stage<k>/<name>"

    @staticmethod
    def key(stage: int | str, name: str) -> str:
        """``stage1/hsi``, ``stage2/stage2``, ``stage3/<task>``; a baseline (stage ``"baseline"``):
        ``baseline/<name>``."""
        return f"{stage}/{name}" if isinstance(stage, str) else f"stage{stage}/{name}"

    def get(self, stage: int | str, name: str) -> dict | None:
        return self.artefacts.get(self.key(stage, name))

    def entry(self, stage: int | str, name: str) -> dict:
        """The record of (stage, name), created empty if missing."""
        return self.artefacts.setdefault(
            self.key(stage, name),
            {
                "stage": stage,
                "name": name,
                "files": {},
                "iterations": 0,
                "gpu_seconds": 0.0,
                "at_goal": False,
                "eval": None,
                "runs": [],
            },
        )

    def record_run(self, stage: int | str, name: str, run: dict, iterations: int | None = None) -> dict:
        """Append one run (commit, device, command, gpu_seconds, ...) and add its GPU seconds to the total."""
        e = self.entry(stage, name)
        e["runs"].append(run)
        e["gpu_seconds"] = round(float(e["gpu_seconds"]) + float(run.get("gpu_seconds", 0.0)), 1)
        if iterations is not None:
            e["iterations"] = int(iterations)
        return e

    def to_json(self) -> str:
        ordered = dict(sorted(self.artefacts.items()))
        return json.dumps({"schema_version": MANIFEST_SCHEMA_VERSION, "artefacts": ordered}, indent=1) + "\n"

    def save(self, path: str | Path) -> Path:
        return atomic_write_text(Path(path), self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> Manifest:
        """The manifest at ``path``; a missing file is an empty manifest."""
        path = Path(path)
        if not path.is_file():
            return cls()
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ManifestError(f"{path}: not readable JSON ({e})") from e
        if not isinstance(data, dict) or data.get("schema_version") != MANIFEST_SCHEMA_VERSION:
            got = data.get("schema_version") if isinstance(data, dict) else type(data).__name__
            raise ManifestError(f"{path}: field 'schema_version': expected {MANIFEST_SCHEMA_VERSION}, got {got!r}")
        arts = data.get("artefacts")
        if not isinstance(arts, dict) or not all(isinstance(v, dict) and "stage" in v for v in arts.values()):
            raise ManifestError(f"{path}: field 'artefacts': expected a mapping of records with a 'stage'")
        return cls(artefacts=arts)
