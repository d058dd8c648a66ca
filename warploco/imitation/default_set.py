"""The embedded default motion set: the synthetic AMASS-format clips plus the committed CMU BVH clips
(``assets/motions/cmu/``), retargeted into one motion library. Used by ``make demo``, pretraining,
the training presets and the experiments, so that they all start from the same real + synthetic set.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

CMU_DIR = Path(__file__).resolve().parents[2] / "assets" / "motions" / "cmu"
"""The committed CMU BVH clips (README there: provenance and the acknowledgement they require)."""


def default_clip_files() -> list[Path]:
    """The committed CMU clips, sorted. Raises FileNotFoundError if the folder holds none."""
    files = sorted(CMU_DIR.glob("*.bvh"))
    if not files:
        raise FileNotFoundError(f"no CMU clips (*.bvh) in {CMU_DIR}; the repository's assets/motions/cmu is missing")
    return files


def build_default_library(out: Path, *, device: str | None = None, seed: int = 0, strict: bool = True) -> Path:
    """Write the default motion library to ``out`` (.npz) and its report beside it (``<stem>.report.json``).

    The synthetic clips (:func:`warploco.imitation.synthetic.generate_clips`, ``seed``) are written to
    a temporary folder, retargeted in one batch with the committed CMU clips
    (:func:`warploco.imitation.retarget.retarget_files`), and the temporary folder is removed.

    Args:
        out: motion library file to write (``.npz``); written atomically.
        device: Warp device (default: CUDA when present).
        seed: synthetic clip seed.
        strict: raise on the first clip that fails instead of skipping it.

    Returns: ``out``.

    Raises:
        ValueError: ``out`` is not an ``.npz`` path, or a clip fails with ``strict``.
        FileNotFoundError: the committed CMU clips are missing.
    """
    from warploco.imitation import quality, retarget, synthetic

    out = Path(out)
    if out.suffix != ".npz":
        raise ValueError(f"build_default_library: out must be an .npz file, got {out}")
    cmu = default_clip_files()
    with tempfile.TemporaryDirectory(prefix="warploco_default_") as tmp:
        synth = synthetic.generate_clips(Path(tmp), seed=seed)
        result = retarget.retarget_files([*synth, *cmu], amass_root=Path(tmp), device=device, strict=strict)
    report = result.save(out)
    log.info("default motion set: %s", quality.format_table(result.report).splitlines()[-1])
    log.info("wrote %s (%d clips, %d frames) and %s", out, result.library.num_clips, result.library.num_frames, report)
    return out
