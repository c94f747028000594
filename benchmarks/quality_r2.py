"""The R2 row of :mod:`benchmarks.quality` (the paper's Table abl_fm): LatentHOI's
representation, a per-frame hand-pose VAE for the finger pose with the global hand and object
motion kept explicit (:mod:`hoflow.models.latenthoi`). Its two extra steps — ``hoflow train
pose-vae`` and ``hoflow encode`` with that pose VAE — come from :func:`r2_steps`; the flow
run (``--variant latenthoi``, the R1 budget) and its sampling are the other rows' steps."""

from __future__ import annotations

from pathlib import Path

R1, R2 = "R1 (pose space)", "R2 (LatentHOI repr.)"

__all__ = ["R1", "R2", "r2_steps", "prepare_r2", "insert_row"]


def r2_steps(store: Path, pose_vae: Path, b: dict, dev: list[str],
             train_args: list[str]) -> list[tuple[str, list[str], Path]]:
    """(step name, ``hoflow`` arguments, the file that marks it done) of R2's inputs:
    the pose VAE at ``pose_vae`` (its run folder's ``last.pt``; ``train_args``: the
    optimisation flags, ``--out`` included) and its tokens in ``store`` (done marker:
    ``encoded_latenthoi.ok`` next to the pose VAE's folder, written by the caller)."""
    return [("train_pose_vae", ["train", "pose-vae", "--data", str(store), "--preset",
                                b["pose_vae_preset"], *dev, *train_args], pose_vae),
            ("encode_latenthoi", ["encode", "--checkpoint", str(pose_vae), "--data",
                                  str(store), "--force", "--no-progress", *dev],
             pose_vae.parent.parent / "encoded_latenthoi.ok")]


def prepare_r2(step, failed: type[Exception], store: Path, pose_vae: Path, b: dict,
               dev: list[str], train_args: list[str]) -> str | None:
    """Run :func:`r2_steps` with the runner's ``step(name, args, done=)``; None when R2's
    inputs are ready, else why the row is missing (a ``failed`` step: its message)."""
    try:
        for name, args, done in r2_steps(store, pose_vae, b, dev, train_args):
            step(name, args, done=done)
            if done.suffix == ".ok":
                done.write_text("R2 tokens written\n")
    except failed as e:
        return f"R2: not available ({e})"
    return None


def insert_row(rows: dict, key: str, value, after: str) -> dict:
    """``rows`` with ``key: value`` placed right after ``after`` (else after the first row)."""
    items = list(rows.items())
    at = next((i + 1 for i, (k, _) in enumerate(items) if k == after), min(1, len(items)))
    return dict(items[:at] + [(key, value)] + items[at:])
