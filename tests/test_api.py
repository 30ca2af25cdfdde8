"""The public Python API (``pspm``, ``pspm.api``): what the commands call, so its outputs are
the commands' own, byte for byte; a cheap ``import pspm``; one-line errors naming the key."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_cli

import pspm
from pspm import api

SHORT = {"duration": 1.0}


@pytest.fixture(scope="module")
def contact():
    return pspm.simulate(pspm.load_config("contact", seed=2, overrides=SHORT))


def test_import_pspm_loads_nothing_heavy():
    code = ("import sys, pspm; heavy = [m for m in ('numpy', 'numba', 'matplotlib', 'pspm.api') if m in sys.modules];"
            "print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_every_public_name_resolves_and_is_the_api_s():
    assert pspm.__all__ == api.__all__
    for name in pspm.__all__:
        assert getattr(pspm, name) is getattr(api, name)
    from pspm.runtime.side import Side

    assert pspm.Side is Side
    assert set(pspm.__all__) <= set(dir(pspm))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        pspm.nope  # noqa: B018


def test_version(capsys):
    assert run_cli("--version") == 0
    assert capsys.readouterr().out.strip() == f"pspm {pspm.__version__}"


def test_load_config_takes_a_mapping_strings_or_pairs():
    a = pspm.load_config("contact", seed=3, overrides={"network.delay.max": 1.5, "master.K": 120.0})
    b = pspm.load_config("contact", seed=3, overrides=["network.delay.max=1.5", ("master.K", 120.0)])
    assert a == b
    assert a["network"]["delay"]["max"] == 1.5 and a["master"]["K"] == 120.0 and a["seed"] == 3
    assert a != pspm.load_config("contact", seed=3)


@pytest.mark.parametrize("kwargs, key", [
    ({"overrides": {"master.K": -1.0}}, "master.K: must be > 0"),
    ({"overrides": {"master.KK": 1.0}}, "unknown config key 'master.KK'"),
    ({"method": "nope"}, "method: unknown method 'nope'"),
])
def test_bad_input_is_one_line_naming_the_key(kwargs, key):
    with pytest.raises(pspm.ConfigError) as exc:
        pspm.load_config("contact", **kwargs)
    assert isinstance(exc.value, ValueError)
    assert str(exc.value).startswith(key) and "\n" not in str(exc.value)


def test_simulate_refuses_what_it_cannot_run():
    with pytest.raises(pspm.ConfigError, match="^cfg: a resolved config"):
        pspm.simulate("contact")
    with pytest.raises(pspm.ConfigError, match="^operator.mode: 'mouse'"):
        pspm.simulate(pspm.load_config("teleop-demo", overrides={"operator.mode": "mouse", **SHORT}))


def test_a_result_s_arrays_are_si_with_their_shapes(contact):
    assert isinstance(contact, pspm.Result)
    n_ticks = int(round(contact.config["duration"] * contact.config["servo_rate"])) + 1
    assert contact.t.shape == (n_ticks,)
    assert contact.servo["x"].shape == (2, n_ticks, 1) and contact.servo["E"].shape == (2, n_ticks)
    assert contact.t[1] == pytest.approx(1e-3)                    # [s] at 1 kHz
    assert contact.servo["x"][0, 0, 0] == pytest.approx(-0.05)    # [m]: the master starts at -50 mm


def test_save_is_pspm_run_byte_for_byte(contact, tmp_path):
    cli = tmp_path / "cli"
    assert run_cli("run", "contact", "--out", cli, "--seed", 2, "--set", "duration=1.0") == 0
    mine = contact.save(tmp_path / "api")
    names = sorted(p.name for p in cli.iterdir())
    assert names == sorted(p.name for p in mine.iterdir())
    assert {"summary.json", "servo.csv", "events.csv", "packets.csv", "figure.png"} <= set(names)
    for f in names:
        assert (cli / f).read_bytes() == (mine / f).read_bytes(), f
    summary = json.loads((mine / "summary.json").read_text())
    assert summary["metrics"] == json.loads(json.dumps(contact.metrics))


def test_tables_are_the_csv_files(contact, tmp_path):
    out = contact.save(tmp_path / "run", plot=False)
    assert contact.tables() == ["servo", "events", "packets"]
    run = pspm.read_run(out)
    assert run.tables() == sorted(contact.tables())
    assert run.config == json.loads(json.dumps(contact.config)) and run.metrics["passivity_margin"] >= 0
    for name in contact.tables():
        mine, back = contact.table(name), run.table(name)
        assert list(mine) == (out / f"{name}.csv").read_text().splitlines()[0].split(",")
        assert list(back) == list(mine)
        for c in mine:
            np.testing.assert_allclose(back[c], mine[c], rtol=1e-11, atol=1e-300, err_msg=c)
    with pytest.raises(KeyError, match="table 've': not in this run; known: servo, events, packets"):
        contact.table("ve")
    with pytest.raises(KeyError, match="no nope.csv"):
        run.table("nope")
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        pspm.read_run(tmp_path)


def test_to_dataframe(contact):
    pd = pytest.importorskip("pandas")
    df = contact.to_dataframe("servo")
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == list(contact.table("servo")) and len(df) == len(contact.t)
    np.testing.assert_array_equal(df["x2"].to_numpy(), contact.servo["x"][1][:, 0])


def test_to_dataframe_without_pandas_names_the_extra(contact, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(pspm.MissingExtra, match=r"pip install 'pspm\[pandas\]'") as exc:
        contact.to_dataframe("events")
    assert exc.value.extra == "pandas"


def test_plot_returns_the_figure(contact):
    from matplotlib.figure import Figure

    fig = contact.plot(title="mine")
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    assert fig.axes[0].get_title() == "mine"
    assert [ax.get_ylabel() for ax in fig.axes] == ["position [mm]", "force [N]", "reservoir [J]"]


def test_compare_is_pspm_compare_as_data(tmp_path, capsys):
    seen = []
    cmp = pspm.compare("stabilize", methods=["pspm", "tdpa"], seed=1, overrides=SHORT, repeat=1,
                       progress=lambda m, r: seen.append((m, r)))
    assert cmp.methods == ("pspm", "tdpa") and [m for m, _ in seen] == ["pspm", "tdpa"]
    assert [r["method"] for r in cmp.rows] == ["pspm", "tdpa"]
    assert cmp.results["tdpa"].method == "tdpa" and cmp.results["tdpa"].tables()[1] == "tdpa"
    assert cmp.rows[0]["passivity_margin"] >= 0
    assert cmp.table().splitlines()[0].startswith("| method | passivity_margin [mJ]")
    cli = tmp_path / "cli"
    assert run_cli("compare", "stabilize", "--methods", "pspm,tdpa", "--seed", 1, "--set", "duration=1.0",
                   "--repeat", 1, "--out", cli) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith(f"-> {cli}/compare.md")
    mine = cmp.save(tmp_path / "api")
    assert sorted(p.name for p in cli.rglob("*")) == sorted(p.name for p in mine.rglob("*"))
    for m, log in (("pspm", "events.csv"), ("tdpa", "tdpa.csv")):
        for f in ("servo.csv", log, "packets.csv"):       # the runs themselves; the timings differ
            assert (cli / m / f).read_bytes() == (mine / m / f).read_bytes(), (m, f)
        assert json.loads((mine / m / "summary.json").read_text())["method"] == m
    head = (mine / "compare.csv").read_text().splitlines()
    assert head[0] == (cli / "compare.csv").read_text().splitlines()[0] and len(head) == 3


def test_compare_methods_are_validated():
    with pytest.raises(pspm.ConfigError, match="^methods: unknown method 'nope'"):
        pspm.compare("stabilize", methods=["pspm", "nope"])
    with pytest.raises(pspm.ConfigError, match="^methods: expected a comma-separated list"):
        pspm.compare("stabilize", methods=[])
    with pytest.raises(pspm.ConfigError, match="^methods: method 'tank' does not apply to mode 'haptic'"):
        pspm.compare("haptic-push", methods=["pspm", "tank"])         # haptic mode: pspm, pd, tdpa (rkh)


def test_a_method_s_config_runs_that_method():
    cfg = pspm.load_config("stabilize", method="tdpa", overrides={"tdpa.reflection": True, **SHORT})
    assert cfg["tdpa"]["reflection"] is True
    res = pspm.simulate(cfg)
    assert res.method == "tdpa" and res.metrics["compare"]["method"] == "tdpa"
    assert res.metrics["core_seconds"] is None          # not timed: simulate runs it once, with logs
    assert pspm.method_names()[:2] == ["pspm", "pd"] and "contact" in pspm.scenario_names()
