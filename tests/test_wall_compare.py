"""``pspm compare`` on a servo-rate wall (mode wall): pd, pspm and tdpa as RKH's PO/PC, the wall's
columns, the methods that do not apply refused in one line."""
import csv

import numpy as np
import pytest

import pspm
from pspm.analysis.compare import WALL_COLUMNS
from pspm.cli import main

OV = {"duration": 2.5}


@pytest.fixture(scope="module")
def cmp():
    return pspm.compare("haptic-wall", overrides=OV, repeat=1)


def test_the_table_has_the_wall_methods_and_columns(cmp, tmp_path):
    assert cmp.methods == ("pd", "pspm", "tdpa")
    assert [r["method"] for r in cmp.rows] == ["pd", "pspm", "rkh"]
    assert all(set(r) == {c for c, _, _ in WALL_COLUMNS} for r in cmp.rows)
    pd_, ps, rkh = cmp.rows
    assert pd_["energy_final"] is None and ps["energy_final"] is not None and rkh["energy_min"] is not None
    assert pd_["K_displayed"] == pytest.approx(3000.0, rel=0.02)        # the plain wall shows its K
    assert cmp.results["tdpa"].config["tdpa"]["kind"] == "rkh"
    cmp.save(tmp_path / "c", plot=False)
    with open(tmp_path / "c" / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["pd", "pspm", "rkh"]
    assert "wall_penetration_max [mm]" in (tmp_path / "c" / "compare.md").read_text()


def test_pd_row_is_the_plain_wall_run(cmp):
    """The comparison runs the one wall driver: its pd row is ``pspm.simulate(cfg, method='pd')``'s."""
    cfg = pspm.load_config("haptic-wall", overrides=OV, method="pd")
    res = pspm.simulate(cfg, method="pd")
    row = dict(res.metrics["compare"], cost_per_tick_us=None)
    assert row == dict(cmp.rows[0], cost_per_tick_us=None)
    assert row["passivity_margin_windowed"] == res.metrics["passivity_margin_windowed"]
    assert row["wall_penetration_max"] == res.metrics["wall_penetration_max"]
    assert np.array_equal(res.servo["x"], cmp.results["pd"].servo["x"])
    # and the methods differ where they should: PSPM's reservoir, RKH's controller
    assert not np.array_equal(cmp.results["tdpa"].servo["tau"], res.servo["tau"])


@pytest.mark.parametrize("method", ["wave", "tank"])
def test_a_method_that_does_not_apply_is_refused_in_one_line(method, capsys):
    rc = main(["compare", "haptic-wall", "--methods", f"pd,{method}", "--out", "/nonexistent/x"])
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert len(err.splitlines()) == 1
    assert f"{method!r}" in err and "mode 'wall'" in err and "pd, pspm, tdpa" in err


def test_api_refuses_too():
    with pytest.raises(pspm.ConfigError, match=r"^methods: method 'wave' does not apply to mode 'wall'"):
        pspm.compare("haptic-wall", methods=["wave"])
