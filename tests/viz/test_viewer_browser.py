"""The viewer page for real in headless Chromium (Debian ``chromium``; skipped when absent).

Loads the page from ``file://`` with SwiftShader WebGL, twice at different times (``?t=``),
and checks: the page's own status line reports success and no uncaught error reached the
console, the canvas is not blank (many pixels differ from the background colour), and the
two screenshots differ (the motion is animated).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fixtures.mano_fixture import write_fake_mano_dir
from hoflow.hands import load_hand

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium")
                                        else None)
pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(CHROMIUM is None, reason="headless chromium not installed")]
BACKGROUND = np.array([0xee, 0xf1, 0xf5])  # scene.background in viewer.js


def _shoot(page: Path, query: str, out: Path, profile: Path) -> str:
    """Screenshot ``page?query`` into ``out``; return chromium's stderr (console included)."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
           "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", "--window-size=900,700", "--virtual-time-budget=8000",
           "--enable-logging=stderr", "--v=0", f"--screenshot={out}",
           page.resolve().as_uri() + query]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    return r.stderr


def _console(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "CONSOLE" in ln]


def test_viewer_renders_in_headless_chromium(tmp_path):
    import imageio.v3 as iio

    from test_viz import make_sequence

    from hoflow.viz import write_viewer
    from hoflow.viz.scene import build_scene

    hand = load_hand("mano", mano_dir=str(write_fake_mano_dir(tmp_path / "mano", seed=3)))
    seqs = [make_sequence(hand, seed=0), make_sequence(hand, seed=1)]
    page = write_viewer(seqs, tmp_path / "page.html", hand=hand)
    scene_v = build_scene(seqs[0], hand=hand).hands[0].vertices
    shots = {}
    for q in ("?t=0.1", "?t=1.0"):
        png = tmp_path / f"shot_{q[3:]}.png"
        err = _shoot(page, q, png, tmp_path / f"profile{q[3:]}")
        console = _console(err)
        status = [ln for ln in console if "hoflow-status:" in ln]
        assert any("hoflow-status: ok samples=2" in ln for ln in status), (q, console[-5:])
        # the page's own decoder reproduces the data: last-frame vertex 0 of the first hand
        check = re.search(r"check=([-0-9.e]+),([-0-9.e]+),([-0-9.e]+)", " ".join(status))
        ref = scene_v[-1, 0]
        assert check and np.allclose([float(c) for c in check.groups()], ref, atol=5e-5), status
        bad = [ln for ln in console if "Uncaught" in ln or "hoflow-status: error" in ln]
        assert not bad, bad
        img = iio.imread(png)[..., :3].astype(int)
        shots[q] = img
        canvas = img[80:620]  # between the title overlay and the control bar
        differs = np.abs(canvas - BACKGROUND).sum(-1) > 30
        assert differs.mean() > 0.05, f"canvas looks blank at {q}"
        assert canvas.std() > 5
    a, b = shots.values()
    changed = np.abs(a - b).sum(-1) > 30
    assert changed.sum() > 200, "screenshots at t=0.1 and t=1.0 do not differ"
