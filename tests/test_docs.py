"""The documentation: the site builds with ``mkdocs build --strict`` (a warning, a broken link or
anchor fails it), its config reference and scenario list are generated from the code and hold
every key and scenario, and the README stays a short page with the two set-up commands."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import IN_CI

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def mkdocs(root, out):
    """``mkdocs build --strict`` of the site at ``root`` into ``out`` -> CompletedProcess (never ``-q``:
    mkdocs then drops the warnings before --strict counts them)."""
    if shutil.which("mkdocs") is None and subprocess.run([sys.executable, "-c", "import mkdocs"]).returncode:
        why = "mkdocs is not installed (pip install '.[docs]', in the dev extra)"
        if IN_CI:
            pytest.fail(f"CI=true and {why}")
        pytest.skip(why)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
           "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)], cwd=root,
                          env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    r = mkdocs(ROOT, out)
    assert r.returncode == 0, f"mkdocs build --strict failed:\n{r.stdout}\n{r.stderr}"
    return out


def test_every_page_of_docs_is_built(site):
    for page in (ROOT / "docs").rglob("*.md"):
        rel = page.relative_to(ROOT / "docs").with_suffix("")
        html = site / ("index.html" if rel.name == "index" else rel / "index.html")
        assert html.is_file(), page
    assert (site / "changelog" / "index.html").is_file()


def test_the_config_reference_has_every_key_of_the_schema(site):
    from pspm.scenarios.config import SCHEMA

    html = (site / "config" / "index.html").read_text()
    rows = re.findall(r"<tr>\s*<td><code>([^<]+)</code></td>", html)
    assert sorted(rows) == sorted(SCHEMA)
    assert "<!-- pspm:" not in html
    # a row: kind, unit, default, allowed range, meaning (master.K: > 0 N/m, default 100)
    row = html[html.index("<td><code>master.K</code></td>"):].split("</tr>")[0]
    cells = re.findall(r"<td>(.*?)</td>", row, re.S)
    assert cells[2] == "N/m" and cells[3] == "<code>100.0</code>" and cells[4] == "&gt; 0"


def test_the_scenario_list_has_every_shipped_scenario(site):
    from pspm.scenarios import scenario_names

    html = (site / "scenarios" / "index.html").read_text()
    listed = html[html.index('id="every-shipped-scenario"'):]
    assert set(re.findall(r"<td><code>([^<]+)</code></td>", listed)) == set(scenario_names())


def test_the_api_reference_is_generated_from_the_docstrings(site):
    html = (site / "reference" / "api" / "index.html").read_text()
    for name in ("load_config", "simulate", "Result", "compare", "Comparison", "read_run"):
        assert f'id="pspm.api.{name}"' in html, name
    assert "Seed of the network" in html          # load_config's seed, from its numpydoc


def test_a_broken_link_fails_the_build(tmp_path):
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / "docs", copy / "docs")
    shutil.copytree(ROOT / "tools" / "docs", copy / "tools" / "docs")
    shutil.copy(ROOT / "mkdocs.yml", copy / "mkdocs.yml")
    shutil.copy(ROOT / "CHANGELOG.md", copy / "CHANGELOG.md")
    (copy / "src").symlink_to(SRC)
    with open(copy / "docs" / "haptics.md", "a") as fh:
        fh.write("\nSee [the missing section](compare.md#no-such-section).\n")
    r = mkdocs(copy, tmp_path / "site")
    assert r.returncode != 0 and "no-such-section" in r.stdout + r.stderr


def test_the_readme_is_short_and_keeps_the_set_up_commands():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    setup = ("pip install '.[sweep,mujoco]' && pspm reproduce --out runs/reproduce",
             "pip install '.[dev]' && python3 -m pytest -q")
    for cmd in setup:
        assert f"```\n{cmd}\n```" in readme, cmd
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci == setup[1]                          # what CI runs is the README's second command
    # every link of the README into docs/ names a page that exists
    for target in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / target).is_file(), target


def test_the_readme_s_python_example_runs(tmp_path, monkeypatch, capsys):
    readme = (ROOT / "README.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert len(code.strip().splitlines()) <= 6                 # import + five lines
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.strip() == "True"           # passive over every window
    assert (tmp_path / "runs" / "contact" / "summary.json").is_file()
