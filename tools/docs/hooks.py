"""MkDocs hooks of pspm's site (``mkdocs.yml``: ``hooks``): the pages generated from the code at
build time, so that they cannot drift from it.

- ``<!-- pspm:config-reference -->`` in a page: the config reference, every key of
  ``pspm.scenarios.SCHEMA`` with its kind, unit, default, allowed range and meaning;
- ``<!-- pspm:scenario-list -->``: every shipped scenario with its mode, duration and
  description;
- ``changelog.md``: the repository's ``CHANGELOG.md`` (its links into ``docs/`` made the site's).
"""
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MARKERS = ("<!-- pspm:config-reference -->", "<!-- pspm:scenario-list -->")

#: the kinds of ``pspm.schema.Spec``, in words
KINDS = {"float": "float", "int": "int", "bool": "bool", "str": "string", "choice": "string",
         "axes": "float or list of `dof` floats", "phases": "list of tables", "strs": "list of strings"}
#: the first table of a key -> the heading of its group
GROUPS = {"": "Run", "master": "The master (side 1)", "slave": "The slave (side 2)", "operator": "The operator",
          "pspm": "PSPM (Algorithm 1)", "network": "The network", "runtime": "The networked runtime",
          "device": "The runtime's devices", "ve": "Haptics: the virtual environment"}


def _cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return json.dumps(v)


def unit_of(doc):
    """The unit a Spec's meaning gives in brackets (``"spring gain ... [N/m]"`` -> ``N/m``), or ''."""
    m = re.search(r"\[([^\]]*)\]", doc)
    if m is None or m.group(1) in ("T_min, T_max", "0, 1"):
        return ""
    return m.group(1)


def allowed(spec):
    """The allowed values of a Spec, in words."""
    if spec.choices:
        return "one of " + ", ".join(f"`{_value(c)}`" for c in spec.choices)
    parts = []
    if spec.gt is not None:
        parts.append(f"> {spec.gt:g}")
    if spec.lo is not None:
        parts.append(f"≥ {spec.lo:g}")
    if spec.hi is not None:
        parts.append(f"≤ {spec.hi:g}")
    return ", ".join(parts) or "any"


def config_reference():
    """The config reference, Markdown: a table per group of keys."""
    from pspm.coupling import METHODS
    from pspm.scenarios.config import DERIVED, SCHEMA

    method_tables = {m.table: m.name for m in METHODS.values() if m.table is not None}
    groups = {}
    for key, spec in SCHEMA.items():
        table = key.split(".", 1)[0] if "." in key else ""
        groups.setdefault(table, []).append((key, spec))
    out = []
    for table, items in groups.items():
        title = GROUPS.get(table) or (f"Method `{method_tables[table]}` (`pspm compare`, its runs only)"
                                      if table in method_tables else f"`{table}`")
        out += [f"### {title}", "", "| key | kind | unit | default | allowed | meaning |", "|---|---|---|---|---|---|"]
        for key, spec in items:
            default = "derived" if key in DERIVED else _value(spec.default)
            out.append(f"| `{key}` | {KINDS.get(spec.kind, spec.kind)} | {_cell(unit_of(spec.doc))} | "
                       f"`{_cell(default)}` | {_cell(allowed(spec))} | {_cell(spec.doc)} |")
        out.append("")
    return "\n".join(out)


def scenario_list():
    """Every shipped scenario, Markdown: name, mode, duration, description."""
    from pspm.scenarios import resolve, scenario_names
    from pspm.scenarios.config import scenario_path

    out = ["| name | mode | duration [s] | description |", "|---|---|---|---|"]
    for name in scenario_names():
        try:
            cfg = resolve(name)
        except ImportError:           # a scene of a missing extra (mujoco): from its file alone
            import tomllib

            raw = tomllib.loads(scenario_path(name).read_text())
            cfg = {"mode": raw.get("mode", "teleop"), "duration": raw.get("duration", 0.0),
                   "description": raw.get("description", "")}
        out.append(f"| `{name}` | {cfg['mode']} | {cfg['duration']:g} | {_cell(cfg['description'])} |")
    return "\n".join(out) + "\n"


def on_page_markdown(markdown, page, config, files):
    if MARKERS[0] in markdown:
        markdown = markdown.replace(MARKERS[0], config_reference())
    if MARKERS[1] in markdown:
        markdown = markdown.replace(MARKERS[1], scenario_list())
    return markdown


def on_files(files, config):
    from mkdocs.structure.files import File

    # the repository's links into docs/ are the site's own pages
    text = (ROOT / "CHANGELOG.md").read_text().replace("](docs/", "](")
    files.append(File.generated(config, "changelog.md", content=text))
    return files
