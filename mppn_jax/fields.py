"""Every ``Config`` field declared once (issue 43): ``declare(default, allowed, doc, kind)`` in its
part's dataclass, and from that one declaration come

* the part's validation (``validate``: the one-line ``ConfigError`` naming the flat field and
  what it allows),
* the command line's flag and its help (``add_flags``, ``flag_values``),
* the JSON round trip (``normalise``: lists back to the tuples the part holds),
* the Config table of docs/usage.md (``markdown``; tests/test_fields.py keeps it current),
* the knob leaf (``leaf``: a numeric knob read as a pytree leaf of its declared dtype; reading
  static structure that way is an error, so a field's kind is checked where it is used).

Kinds: ``"problem"`` (what the env and its policy are), ``"static"`` (structure the jitted step
closes over: changing it recompiles), ``"knob"`` (pytree leaves: sweeping it never recompiles),
``"run"`` (the host loop: length, seed, files). tests/test_fields.py checks each declaration's
kind against what ``knobs.resolve`` makes of the field.

This module imports nothing of the package's but ``errors`` (it is the lowest layer with it), so
the parts and the operators that read their knobs (``variation/``) can all use it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
from typing import Any, Callable, Dict, Iterable, Optional, Sequence, Tuple, Union

import numpy as np

from mppn_jax.errors import ConfigError

KINDS = ("problem", "static", "knob", "run")
_MISSING = object()


def fail(field: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"config.{field}: got {value!r}; allowed: {allowed}")


def is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def is_num(v) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(v)


def as_tuple(v) -> tuple:
    return tuple(v) if isinstance(v, (tuple, list)) else (v,)


@dataclasses.dataclass(frozen=True)
class Allowed:
    """The values a field allows, and how they are written.

    Attributes:
        text: what errors and the docs table say (``"an integer >= 4"``), or a ``() -> str``
            giving it when shown (``describe``).
        ok: ``value -> bool`` (may raise its own ``ConfigError``, as the registries do).
        bad: a value ``ok`` refuses (tests/test_fields.py feeds it to every field).
        flag: argparse keyword arguments of the field's flag; ``None``: the CLI writes its own.
        to_value: the flag's parsed value -> the field's (``nargs`` lists, ``on``/``off``).
        normalise: the field's value as the part holds it (JSON lists -> tuples).
        dtype: the leaf's dtype when the field is a numeric knob.
        hint: ``() -> str`` shown in the help instead of ``text`` (the registered names).
    """

    text: Union[str, Callable[[], str]]
    ok: Callable[[Any], bool]
    bad: Any
    flag: Optional[Callable[[], Dict[str, Any]]] = None
    to_value: Callable[[Any], Any] = lambda v: v
    normalise: Callable[[Any], Any] = lambda v: v
    dtype: Optional[str] = None
    hint: Optional[Callable[[], str]] = None

    def describe(self) -> str:
        return self.text() if callable(self.text) else self.text


def _or_none(none: Optional[str], text: str, ok: Callable[[Any], bool]):
    if none is None:
        return text, ok
    return f"{none} or {text}", (lambda v: v is None or ok(v))


def _bounds(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi}"
    return ""


def _within(v, lo, hi, lo_open, hi_open) -> bool:
    return ((lo is None or (v > lo if lo_open else v >= lo)) and
            (hi is None or (v < hi if hi_open else v <= hi)))


def integer(lo=None, hi=None, *, hi_open=False, none=None, note="", hi_text=None) -> Allowed:
    """An integer in the bounds; ``none`` (e.g. ``"None (= tau)"``) lets ``None`` through."""
    text = "an integer " + _bounds(lo, hi_text or hi, False, hi_open) + note
    text, ok = _or_none(none, text, lambda v: is_int(v) and _within(v, lo, hi, False, hi_open))
    bad = (lo - 1) if lo is not None else 1.5
    return Allowed(text, ok, bad, lambda: {"type": int, "metavar": "INT"}, dtype="int32")


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, none=None) -> Allowed:
    """A finite number in the bounds; ``none`` lets ``None`` through."""
    text = ("a number " + _bounds(lo, hi, lo_open, hi_open)) if (lo, hi) != (None, None) else "a finite number"
    text, ok = _or_none(none, text, lambda v: is_num(v) and _within(v, lo, hi, lo_open, hi_open))
    bad = (lo - 1) if lo is not None else (hi + 1) if hi is not None else float("nan")
    return Allowed(text, ok, bad, lambda: {"type": float, "metavar": "X"}, dtype="float32")


def boolean(none: Optional[str] = None) -> Allowed:
    """``True``/``False``; ``none`` lets ``None`` through (the flag is then ``on``/``off``)."""
    if none is None:
        return Allowed("true | false", lambda v: isinstance(v, bool), "yes",
                       lambda: {"action": argparse.BooleanOptionalAction})
    return Allowed(f"{none} | true | false", lambda v: v is None or isinstance(v, bool), "yes",
                   lambda: {"choices": ("on", "off")}, to_value=lambda v: v == "on")


def choice(values: Union[Sequence[str], Callable[[], Sequence[str]]], none: Optional[str] = None) -> Allowed:
    """One of ``values`` (or a callable giving them, read when checked: registries grow)."""
    get = values if callable(values) else (lambda: tuple(values))

    def ok(v):
        return (none is not None and v is None) or (isinstance(v, str) and v in get())

    def text():  # read when shown: a registry may have grown since the declaration
        return (f"{none} | " if none else "") + " | ".join(get())

    return Allowed(text, ok, "no_such_choice", lambda: {"choices": tuple(get())})


def integers(lo: int = 1) -> Allowed:
    """A non-empty list of integers >= ``lo`` (held as a tuple)."""
    return Allowed(f"a non-empty list of integers >= {lo}",
                   lambda v: isinstance(v, tuple) and bool(v) and all(is_int(h) and h >= lo for h in v), (),
                   lambda: {"type": int, "nargs": "+", "metavar": "INT"}, to_value=tuple,
                   normalise=lambda v: tuple(v) if isinstance(v, (list, tuple)) else v)


def numbers(text: str, lo=None) -> Allowed:
    """``None`` or a list of finite numbers (>= ``lo``), e.g. one per party."""
    return Allowed(text, lambda v: v is None or (isinstance(v, tuple) and all(is_num(x) and (lo is None or x >= lo)
                                                                              for x in v)), ("x",),
                   lambda: {"type": float, "nargs": "+", "metavar": "X"}, to_value=tuple,
                   normalise=lambda v: tuple(v) if isinstance(v, list) else v)


def per_party(lo: float = 0.0, hi: Optional[float] = None) -> Allowed:
    """One number for every party or one per party, in [lo, hi]."""
    text = f"a number {_bounds(lo, hi, False, False)} or one such number per party"

    def ok(v):
        vals = v if isinstance(v, tuple) else (v,)
        return bool(vals) and all(is_num(x) and _within(x, lo, hi, False, False) for x in vals)

    return Allowed(text, ok, lo - 1, lambda: {"type": float, "nargs": "+", "metavar": "X"},
                   to_value=lambda v: v[0] if len(v) == 1 else tuple(v),
                   normalise=lambda v: tuple(v) if isinstance(v, list) else v, dtype="float32")


def custom(text: str, ok: Callable[[Any], bool], bad: Any, flag=None, **kw) -> Allowed:
    return Allowed(text, ok, bad, flag, **kw)


@dataclasses.dataclass(frozen=True)
class Declared:
    """A field's one declaration (dataclass field metadata under ``"mppn"``)."""

    allowed: Allowed
    doc: str
    kind: str
    flag: Optional[str]  # "--name"; None: no flag (set it with --config)


def declare(default: Any = _MISSING, allowed: Allowed = None, doc: str = "", kind: str = "static", *,
            factory: Optional[Callable[[], Any]] = None, flag: Any = True) -> Any:
    """A part's field: its default, the values it allows, a one-line doc and its kind.

    Args:
        flag: ``True`` = ``--<name with dashes>``, a string = that flag (written by the CLI
            itself when ``allowed.flag`` is ``None``), ``False`` = none (``--config`` sets it).
    """
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}; allowed: {' | '.join(KINDS)}")
    meta = {"mppn": (allowed, doc, kind, flag)}  # the flag's name comes with the field's (declarations)
    if factory:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@functools.lru_cache(maxsize=None)
def declarations(cls) -> Tuple[Tuple[str, Declared, Any], ...]:
    """``(name, declaration, default)`` of every declared field of a part class, in order
    (read once per class: every part's construction validates through it)."""
    out = []
    for f in dataclasses.fields(cls):
        raw = f.metadata.get("mppn")
        if raw is None:
            continue
        allowed, doc, kind, flag = raw
        flag = ("--" + f.name.replace("_", "-")) if flag is True else (flag or None)
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        out.append((f.name, Declared(allowed, doc, kind, flag), default))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def _by_name(cls) -> Dict[str, Declared]:
    return {n: d for n, d, _ in declarations(cls)}


def declaration(cls, name: str) -> Declared:
    return _by_name(cls)[name]


def validate(part) -> None:
    """Normalise and check every declared field of ``part`` (a frozen dataclass), in order."""
    for name, d, _ in declarations(type(part)):
        value = d.allowed.normalise(getattr(part, name))
        object.__setattr__(part, name, value)
        if not d.allowed.ok(value):
            fail(name, value, d.allowed.describe())


def leaf(part, name: str, value: Any = _MISSING):
    """The numeric knob ``name`` of ``part`` (a part or a ``Config``), or a value derived from
    it, as a pytree leaf of the field's declared dtype.

    Raises:
        TypeError: ``name`` is not declared a knob (static structure must not become a leaf).
    """
    import jax.numpy as jnp

    part = part.part_of(name) if hasattr(part, "part_of") else part  # a whole Config: the part holding it
    d = declaration(type(part), name)
    if d.kind != "knob":
        raise TypeError(f"Config field {name!r} is declared {d.kind!r}, not 'knob': it cannot be a leaf")
    return jnp.asarray(getattr(part, name) if value is _MISSING else value, d.allowed.dtype or "float32")


# ---- the command line -------------------------------------------------------------------------
def _help(d: Declared, default: Any) -> str:
    shown = d.allowed.hint() if d.allowed.hint else d.allowed.describe()
    return f"{d.doc} ({shown}; default {default!r})".replace("%", "%%")


def add_flags(parser: argparse.ArgumentParser, parts: Iterable[Tuple[str, type]]) -> None:
    """One flag per declared field with ``allowed.flag``, in an argument group per part."""
    for _, cls in parts:
        group = parser.add_argument_group((cls.__doc__ or cls.__name__).strip().splitlines()[0])
        for name, d, default in declarations(cls):
            if d.flag and d.allowed.flag is not None:
                group.add_argument(d.flag, dest=name, default=None, help=_help(d, default), **d.allowed.flag())


def flag_values(args: argparse.Namespace, parts: Iterable[Tuple[str, type]]) -> Dict[str, Any]:
    """The fields the flags set (those given), as the parts hold them."""
    out = {}
    for _, cls in parts:
        for name, d, _ in declarations(cls):
            if d.flag and d.allowed.flag is not None and getattr(args, name, None) is not None:
                out[name] = d.allowed.to_value(getattr(args, name))
    return out


def markdown(parts: Iterable[Tuple[str, type]]) -> str:
    """The Config table of docs/usage.md: one table per part, a row per field."""
    lines = []
    for part, cls in parts:
        lines += [f"**`{part}`** ({(cls.__doc__ or '').strip().splitlines()[0]})", "",
                  "| field | kind | default | allowed | flag | meaning |", "|---|---|---|---|---|---|"]
        for name, d, default in declarations(cls):
            cell = lambda s: str(s).replace("|", "\\|")  # noqa: E731
            flag = f"`{d.flag}`" if d.flag else "(`--config`)"
            if d.flag and d.allowed.flag and d.allowed.flag().get("action") is argparse.BooleanOptionalAction:
                flag += f" / `--no-{d.flag[2:]}`"
            lines.append(f"| `{name}` | {d.kind} | `{default!r}` | {cell(d.allowed.describe())} | {flag} | "
                         f"{cell(d.doc)} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
