"""``--hands right|left|both|auto`` of ``hoflow generate`` / ``demo`` / ``sample`` reaches the
pipeline (default auto: the model decides) and a bad value is refused with exit 2."""

from __future__ import annotations

import pytest

from fixtures.bad_inputs import write_box
from hoflow.cli import main

FAST = ["--no-view", "--no-metrics", "--no-refine"]


@pytest.mark.parametrize("extra,want", [([], "auto"), (["--hands", "both"], "both"),
                                        (["--hands", "left"], "left")])
def test_generate_passes_hands(fake, tmp_path, extra, want):
    box = write_box(tmp_path / "box.obj")
    assert main(["generate", "--text", "lift the box", "--object", str(box), "--out",
                 str(tmp_path / "o"), *FAST, *extra]) == 0
    assert fake.calls[-1][2]["hands"] == want


def test_demo_passes_hands_and_refuses_a_bad_value(fake, tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--hands", "right", *FAST]) == 0
    assert fake.calls[-1][2]["hands"] == "right"
    with pytest.raises(SystemExit) as e:   # argparse's own choice check
        main(["demo", "--out", str(tmp_path / "e"), "--hands", "three", *FAST])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--hands" in err and "Traceback" not in err


@pytest.mark.parametrize("command", ["generate", "demo", "sample"])
def test_help_lists_hands(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = capsys.readouterr().out
    assert "--hands" in out and "auto" in out


def test_pipeline_hands_option_values():
    from hoflow.errors import InputError
    from hoflow.pipeline.core import hands_option

    assert hands_option(None) is None and hands_option("auto") is None
    assert hands_option("both") == ("right", "left")
    assert hands_option(["left", "right", "left"]) == ("right", "left")
    assert hands_option(("left",)) == ("left",)
    for bad in ("three", [], ["up"], [1]):
        with pytest.raises(InputError):
            hands_option(bad)
