"""The scripts of ``examples/`` run, headless and quickly (short durations), and do what they say."""
import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(autouse=True)
def headless(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")


def test_every_example_is_tested():
    tested = {"custom_scenario", "parameter_study", "read_run", "custom_device"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_custom_scenario(tmp_path, capsys):
    res = load("custom_scenario").main(["--out", str(tmp_path / "run"), "--duration", "3"])
    assert res.config["name"] == "my-contact-2dof" and res.config["dof"] == 2
    assert res.servo["x"].shape[2] == 2 and res.metrics["passivity_margin"] >= 0
    assert (tmp_path / "run" / "figure.png").is_file() and (tmp_path / "run" / "summary.json").is_file()
    assert "passivity margin" in capsys.readouterr().out


def test_parameter_study(tmp_path):
    mod = load("parameter_study")
    rows = mod.main(["--out", str(tmp_path / "study.png"), "--duration", "2"])
    assert set(rows) == {"pspm", "pd"}
    assert rows["pspm"]["margin"].shape == (len(mod.DELAYS),) and (rows["pspm"]["margin"] >= 0).all()
    assert (tmp_path / "study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_read_run(tmp_path, capsys):
    run = load("read_run").main(["--out", str(tmp_path / "run"), "--duration", "1"])
    assert run.tables() == ["events", "packets", "servo"] and run.summary["scenario"] == "contact"
    out = capsys.readouterr().out
    assert "passivity margin" in out and "side 2" in out


def test_custom_device(capsys):
    side, dev = load("custom_device").main(["--duration", "0.6"])
    m = side.metrics(0.0)
    assert m["ticks"] == 601 and m["events"] > 5
    # the set-position stepped 20 mm at 0.2 s: the custom device was driven towards it
    assert 0.005 < dev.x[0] - side.cfg["slave"]["x0"] < 0.03
    assert "custom device" in capsys.readouterr().out
