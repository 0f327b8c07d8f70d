"""CHIP: Context-conditioned Humanoid Interaction Prior."""

from pathlib import Path

__version__ = "0.1.0"

PACKAGE_ROOT = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
ASSETS_DIR = REPO_ROOT / "assets"
CONFIGS_DIR = REPO_ROOT / "configs"


def repo_path(p) -> Path:
    """``p`` as given when absolute or present from the working directory, else relative to the repository root
    (how every stage resolves corpus, experts and checkpoint paths)."""
    path = Path(p)
    return path if path.is_absolute() or path.exists() else REPO_ROOT / path
