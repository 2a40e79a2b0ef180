"""Command-line flags made from a config dataclass, so that a command does not re-declare
the config's fields.

``flags_of(CollectConfig)`` is a frozen, keyword-only dataclass with one field per field of
``CollectConfig``: its type, default and help text (the config docstring's ``Attributes:``
entry) come from the config class; a command inherits it and adds its own flags
(``--json``, ``--quiet``)::

    @dataclass(frozen=True)
    class Collect(flags_of(CollectConfig)):
        quiet: bool = False

        def run(self):
            collect(build(self, CollectConfig), ...)

tyro parses it like any dataclass (one flag per field, ``--batch-size`` for
``batch_size``). The config itself is made by :func:`build` after the flags passed the
command-line checks (:mod:`kinbi.cli.checks`), so that its ``__post_init__`` validation
runs once, after them, and its errors stay kinbi's one-line errors: tyro would wrap a
``ValueError`` raised while it builds a nested config into a box of its own.

Where the command line differs from the config, and only there, a command says so:
``rename`` (``kind`` is ``--policy``), ``defaults`` (``--device auto``), ``types``
(``--out`` optional where the config requires it), ``help`` (a flag's text for the command
line), ``exclude`` (fields the command sets itself or that are nested configs).
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

_CONFIG = "__kinbi_config__"
_FLAG_OF_FIELD = "__kinbi_flag_of_field__"
_TIDY = "__kinbi_tidy_help__"


def field_docs(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of ``cls``'s docstring by field name, as plain text.

    An entry ``name: text`` (or ``a, b, c: text``, one text for several fields, which then
    names them) runs on over the lines indented below it; reST markup is reduced to its text
    (``:data:`KINDS``` → ``KINDS``, ````osc```` → ``osc``)."""
    lines = (cls.__doc__ or "").expandtabs().splitlines()
    docs: dict[str, str] = {}
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        return docs
    entry_indent = None
    names: list[str] = []
    text: list[str] = []

    def flush():
        prefix = f"{', '.join(names)}: " if len(names) > 1 else ""  # whose text it is
        for name in names:
            docs[name] = prefix + _plain(" ".join(text))

    for line in lines[start + 1:]:
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        if entry_indent is None:
            entry_indent = indent
        if indent < entry_indent:  # the section ended
            break
        head = re.match(r"\s*([A-Za-z_][\w, ]*):(\s|$)", line) if indent == entry_indent else None
        if head:
            flush()
            names = [n.strip() for n in head.group(1).split(",")]
            text = [line[head.end():].strip()]
        else:
            text.append(line.strip())
    flush()
    return docs


def _plain(text: str) -> str:
    text = re.sub(r":\w+:`~?(?:[\w.]*\.)?([^`]+)`", r"\1", text)  # :data:`~a.b.KINDS` → KINDS
    return text.replace("``", "").strip()


def flags_of(config: type, *, rename: Mapping[str, str] | None = None,
             defaults: Mapping[str, Any] | None = None, types: Mapping[str, Any] | None = None,
             help: Mapping[str, str] | None = None, exclude: Iterable[str] = ()) -> type:
    """A frozen keyword-only dataclass of flags for the fields of the dataclass ``config``
    (see the module docstring). ``rename``: config field → flag field; ``defaults``,
    ``types``, ``help``: by flag field; ``exclude``: config fields without a flag."""
    rename = dict(rename or {})
    defaults, types, help = dict(defaults or {}), dict(types or {}), dict(help or {})
    exclude = set(exclude)
    hints = typing.get_type_hints(config)
    docs = field_docs(config)
    known = {f.name for f in dataclasses.fields(config)}
    unknown = (set(rename) | exclude) - known
    flag_names = {rename.get(n, n) for n in known - exclude}
    unknown |= (set(defaults) | set(types) | set(help)) - flag_names
    if unknown:
        raise TypeError(f"flags_of({config.__name__}): no such fields: {sorted(unknown)}")
    spec = []
    flag_of_field = {}
    for f in dataclasses.fields(config):
        if f.name in exclude or not f.init:
            continue
        name = rename.get(f.name, f.name)
        flag_of_field[f.name] = name
        if name in defaults:
            default = defaults[name]
        elif f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = dataclasses.MISSING
        text = help.get(name, docs.get(f.name))
        spec.append((name, types.get(name, hints[f.name]), dataclasses.field(
            default=default, metadata={} if text is None else {"help": text})))
    flags = dataclasses.make_dataclass(f"{config.__name__}Flags", spec, frozen=True,
                                       kw_only=True)
    flags.__doc__ = f"Command-line flags of :class:`{config.__module__}.{config.__name__}`."
    setattr(flags, _CONFIG, config)
    setattr(flags, _FLAG_OF_FIELD, flag_of_field)
    return flags


def tidy_help(command: type) -> type:
    """``command`` with every field's attribute docstring as its help text on one line.

    tyro starts a new help line at each source line that does not begin with a letter,
    which an indented continuation line never does, so a two-line docstring printed as two
    ragged lines; the text given as field metadata (as :func:`flags_of` does) is wrapped
    to the terminal instead. Fields that already have help text keep it. Returns
    ``command`` (changed in place, once)."""
    import docstring_parser

    if command.__dict__.get(_TIDY):
        return command
    docs = {}
    for cls in reversed(command.__mro__):
        if dataclasses.is_dataclass(cls) and cls.__module__ != "builtins":
            docs.update({p.arg_name: p.description for p in
                         docstring_parser.parse_from_object(cls).params if p.description})
    for f in dataclasses.fields(command):
        if "help" not in f.metadata and f.name in docs:
            f.metadata = types.MappingProxyType({**f.metadata,
                                                 "help": _plain(" ".join(docs[f.name].split()))})
    setattr(command, _TIDY, True)
    return command


def build(command: Any, config: type, **fields: Any) -> Any:
    """The ``config`` that ``command``'s flags (of :func:`flags_of` ``(config)``) give;
    ``fields``: config fields the command sets itself (excluded flags) or overrides."""
    for base in type(command).__mro__:
        if base.__dict__.get(_CONFIG) is config:
            values = {name: getattr(command, flag)
                      for name, flag in base.__dict__[_FLAG_OF_FIELD].items()}
            return config(**(values | fields))
    raise TypeError(f"{type(command).__name__} has no flags of {config.__name__}")
