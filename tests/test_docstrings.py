"""Every public function of the public API documents exactly its parameters (numpydoc), as
python-control's ``docstrings_test.py`` checks: the names of a docstring's ``Parameters``
section are the signature's, in the same order, and every public name has a docstring.

The public API: ``pspm`` (all of ``pspm.api.__all__``: functions, and the public methods and
properties of its classes), the class ``pspm.Side`` (its ``Parameters`` against ``__init__``),
and the figure functions the API returns (``pspm.plotting.run_figure``, ``compare_figure``).
"""
import dataclasses
import inspect
import re

import pytest

from pspm import api
from pspm.plotting import compare_figure, run_figure
from pspm.runtime.side import Side

SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}\s*$", re.M)


def section(doc, title):
    """The lines of a numpydoc section (``Parameters``, ``Attributes``), or None if absent."""
    heads = list(SECTION.finditer(doc))
    for i, m in enumerate(heads):
        if m.group(1) == title:
            end = heads[i + 1].start() if i + 1 < len(heads) else len(doc)
            return doc[m.end():end].splitlines()
    return None


def documented(lines):
    """The parameter names of a section's lines: the unindented ``name : type`` (or ``a, b : type``,
    or a bare ``name``) lines."""
    names = []
    for line in lines:
        if line and not line[0].isspace():
            names += [n.strip() for n in line.split(" : ", 1)[0].split(",")]
    return names


def parameters(fn):
    out = []
    for p in inspect.signature(fn).parameters.values():
        if p.name in ("self", "cls"):
            continue
        out.append({p.VAR_POSITIONAL: f"*{p.name}", p.VAR_KEYWORD: f"**{p.name}"}.get(p.kind, p.name))
    return out


def problems(fn, *, doc=None, name=None):
    """What is wrong with ``fn``'s documented parameters (empty: nothing)."""
    name = name or fn.__qualname__
    doc = inspect.getdoc(fn) if doc is None else doc
    if not doc:
        return [f"{name}: no docstring"]
    want = parameters(fn)
    sec = section(doc, "Parameters")
    if sec is None:
        return [f"{name}: parameters {want} but no Parameters section"] if want else []
    got = documented(sec)
    return [] if got == want else [f"{name}: documents {got}, its signature has {want}"]


def public_callables():
    """(name, function, docstring to check or None) of every public function of the API."""
    out = []
    for name in api.__all__:
        obj = getattr(api, name)
        if inspect.isfunction(obj):
            out.append((name, obj, None))
        elif inspect.isclass(obj) and obj.__module__ == api.__name__:
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if isinstance(member, property):
                    out.append((f"{name}.{attr}", member.fget, None))
                elif isinstance(member, (classmethod, staticmethod)):
                    out.append((f"{name}.{attr}", member.__func__, None))
                elif inspect.isfunction(member):
                    out.append((f"{name}.{attr}", member, None))
    out.append(("Side", Side.__init__, inspect.getdoc(Side)))
    out.append(("Side.run", Side.run, None))
    out += [("run_figure", run_figure, None), ("compare_figure", compare_figure, None)]
    return out


@pytest.mark.parametrize("name, fn, doc", public_callables(), ids=[c[0] for c in public_callables()])
def test_parameters_match_the_signature(name, fn, doc):
    assert problems(fn, doc=doc, name=name) == []


@pytest.mark.parametrize("cls", [c for c in (getattr(api, n) for n in api.__all__)
                                 if dataclasses.is_dataclass(c) and c.__module__ == api.__name__])
def test_dataclass_attributes_are_its_fields(cls):
    sec = section(inspect.getdoc(cls), "Attributes")
    assert sec is not None, f"{cls.__name__}: no Attributes section"
    assert documented(sec) == [f.name for f in dataclasses.fields(cls)]


def test_every_public_class_and_function_has_a_docstring():
    for name in api.__all__:
        if name == "Side":
            continue
        assert inspect.getdoc(getattr(api, name)), name


# the check itself: it must see a missing, an extra, a misordered and an undocumented parameter
def test_the_check_catches_mismatches():
    def f(a, *, b=1):
        """One line.

        Parameters
        ----------
        a : float
            An a [m].
        c : int
            Not a parameter.
        """

    def g(a, b):
        """One line."""

    def h(a, b):
        """One line.

        Parameters
        ----------
        b, a : float
            Both.
        """

    def ok(x, *args, **kw):
        """One line.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Positions [m].
        *args
            More.
        **kw
            Options.

        Returns
        -------
        y : float
        """

    assert problems(f) == ["test_the_check_catches_mismatches.<locals>.f: documents ['a', 'c'], its signature "
                           "has ['a', 'b']"]
    assert "no Parameters section" in problems(g)[0]
    assert problems(h) and problems(ok) == []
