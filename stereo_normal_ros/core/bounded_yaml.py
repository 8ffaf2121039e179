# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
YAML text to Python objects at a bounded cost: the reader of the observation files.

:func:`load_yaml` returns what ``yaml.safe_load`` returns for one document
(YAML 1.1 as PyYAML reads it), but within bounds checked while it reads:
a nesting depth, a number of nodes and a length of numbers; it refuses
duplicate keys and tags beyond YAML's standard scalars, sequences and
mappings, and shares an aliased object instead of copying it. Every problem
is a one-line ``ValueError`` naming the source and the line and column.

It builds the objects from the events of PyYAML's parser (libyaml through
``yaml.CParser`` where installed, else PyYAML's pure-Python parser, about 4x
slower) in one loop with an explicit stack: no recursion, no node graph,
numbers and plain text on fast paths, the garbage collector paused (only
acyclic lists and dicts are built; collecting meanwhile took 2.9x the time
of a 5 MB file). Time and memory are linear in the text's length.
"""

import gc
import re
import reprlib
from typing import Any, Callable, Optional

import yaml

__all__ = ['load_yaml', 'PROGRESS_EVENTS', 'short_repr', 'YAML_PARSER']

_PARSER: Any = getattr(yaml, 'CSafeLoader', None) if getattr(yaml, '__with_libyaml__', False) \
    else None
#: The YAML parser in use: ``'libyaml'`` (PyYAML's C binding) or ``'pure-python'``.
YAML_PARSER = 'libyaml' if _PARSER is not None else 'pure-python'
if _PARSER is None:
    _PARSER = yaml.SafeLoader
#: Progress is reported after every this many parser events (and at the end).
PROGRESS_EVENTS = 1 << 16

# Fast paths for the numbers YAML 1.1 (PyYAML's resolver) reads as float or int;
# anything else goes through PyYAML's own resolver and constructor.
_FAST_FLOAT = re.compile(r'[-+]?[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?|\.[0-9]+(?:[eE][-+][0-9]+)?')
_FAST_INT = re.compile(r'[-+]?(?:0|[1-9][0-9]*)')
_TAG = 'tag:yaml.org,2002:'
_NUMBER_TAGS = frozenset((_TAG + 'int', _TAG + 'float'))
_SCALAR_TAGS = frozenset(_TAG + name for name in (
    'str', 'int', 'float', 'bool', 'null', 'timestamp', 'binary'))
_SEQUENCE_TAGS = frozenset((None, '!', _TAG + 'seq'))
_MAPPING_TAGS = frozenset((None, '!', _TAG + 'map'))
_NO_KEY = object()
# Most scalars remembered by their tag and text (``yes``, ``~``, ``0x1F`` ...).
_CACHE_SIZE = 4096
_STANDARD_ONLY = "only YAML's standard scalars, sequences and mappings"

_repr = reprlib.Repr()
_repr.maxstring = 60
_repr.maxother = 60
_repr.maxlong = 40
_repr.maxlist = _repr.maxtuple = _repr.maxdict = 6
_repr.maxlevel = 3


def short_repr(value: object) -> str:
    """Return a bounded repr of a value for a message (no recursion, no huge text)."""
    try:
        return _repr.repr(value)
    except Exception:   # noqa: B902 - a repr that fails must not hide the real error
        return f'<{type(value).__name__}>'


def _problem(exc):
    """Return the first line of what an exception says (its type if nothing)."""
    text = getattr(exc, 'problem', None) or str(exc)
    return (text.splitlines() or [type(exc).__name__])[0]


def _where(event):
    mark = event.start_mark
    return f'line {mark.line + 1}, column {mark.column + 1}'


class _Builder:
    """Builds a YAML document's Python objects from parser events, within the bounds."""

    def __init__(self, source, max_depth, max_nodes, max_number_chars):
        self.source = source
        self.max_depth = max_depth
        self.max_nodes = max_nodes
        self.max_number_chars = max_number_chars
        self.constructor = yaml.constructor.SafeConstructor()
        # PyYAML's implicit resolvers by first character (its Resolver.resolve, unrolled).
        table = yaml.resolver.Resolver.yaml_implicit_resolvers
        wildcard = tuple(table.get(None, ()))
        self.resolvers = {first: tuple(resolvers) + wildcard
                          for first, resolvers in table.items() if first is not None}
        self.wildcard = wildcard
        # First characters of plain scalars that no implicit resolver looks at: text.
        self.plain_text = frozenset() if wildcard else frozenset(
            chr(c) for c in range(32, 127) if chr(c) not in table)
        # Scalars read the slow way, by tag and text (their values are immutable).
        self.cache = {}

    def fail(self, event, problem):
        raise ValueError(f'{self.source}: {problem} at {_where(event)}')

    def number_text(self, event, value):
        if len(value) > self.max_number_chars:
            self.fail(event, f'a number of {len(value)} characters (at most '
                      f'{self.max_number_chars})')

    def scalar(self, event):
        """Return a scalar event's value as PyYAML's safe loader would."""
        value = event.value
        tag = event.tag
        if tag is None or tag == '!':
            if not event.implicit[0]:
                return value        # quoted: text
            for tag, regexp in self.resolvers.get(value[:1], self.wildcard):
                if regexp.match(value):
                    break
            else:
                return value
            if tag not in _SCALAR_TAGS:
                return value        # '<<', '=' and the like: plain text here
        elif tag not in _SCALAR_TAGS:
            self.fail(event, f'unsupported tag {short_repr(tag)} ({_STANDARD_ONLY})')
        if tag in _NUMBER_TAGS:
            self.number_text(event, value)
        key = (tag, value)
        cached = self.cache.get(key, _NO_KEY)
        if cached is not _NO_KEY:
            return cached
        try:
            result = self.constructor.yaml_constructors[tag](
                self.constructor, yaml.ScalarNode(tag, value))
        except (ValueError, TypeError, ArithmeticError, AttributeError, LookupError,
                yaml.YAMLError) as exc:
            reason = f' ({_problem(exc)})' if isinstance(exc, (ValueError, yaml.YAMLError)) \
                else ''
            self.fail(event, f'cannot read {short_repr(value)} as {tag[len(_TAG):]}{reason}')
        if len(self.cache) < _CACHE_SIZE:
            self.cache[key] = result
        return result

    def build(self, loader, length, progress):
        """Return the document of the loader's stream (None if empty)."""
        scalar_event, alias_event = yaml.ScalarEvent, yaml.AliasEvent
        sequence_start, mapping_start = yaml.SequenceStartEvent, yaml.MappingStartEvent
        sequence_end, mapping_end = yaml.SequenceEndEvent, yaml.MappingEndEvent
        document_start, stream_end = yaml.DocumentStartEvent, yaml.StreamEndEvent
        get_event = loader.get_event
        float_text, int_text = _FAST_FLOAT.fullmatch, _FAST_INT.fullmatch
        plain_text = self.plain_text
        max_depth, max_nodes = self.max_depth, self.max_nodes
        max_number_chars = self.max_number_chars
        stack, keys, interned, anchors = [], [], {}, {}
        document, documents, nodes, events = None, 0, 0, 0
        while True:
            event = get_event()
            events += 1
            if progress is not None and not events % PROGRESS_EVENTS:
                progress(min(event.start_mark.index / length, 1.0) if length else 1.0)
            kind = type(event)
            if kind is scalar_event:
                # Inline fast paths: plain numbers and plain text no resolver looks at.
                value = event.value
                if event.tag is not None or not event.implicit[0] or not value \
                        or len(value) > max_number_chars:
                    value = self.scalar(event)
                elif value[0] in plain_text:
                    pass
                elif float_text(value):
                    value = float(value)
                elif int_text(value):
                    value = int(value)
                else:
                    value = self.scalar(event)
                if event.anchor is not None:
                    anchors[event.anchor] = value
            elif kind is sequence_start or kind is mapping_start:
                if len(stack) >= max_depth:
                    self.fail(event, f'collections nested deeper than {max_depth} levels')
                if event.tag not in (_SEQUENCE_TAGS if kind is sequence_start
                                     else _MAPPING_TAGS):
                    self.fail(event, f'unsupported tag {short_repr(event.tag)} ({_STANDARD_ONLY})')
                nodes += 1
                stack.append([] if kind is sequence_start else {})
                keys.append(_NO_KEY)
                if event.anchor is not None:
                    anchors[event.anchor] = stack[-1]
                continue
            elif kind is sequence_end or kind is mapping_end:
                value = stack.pop()
                if keys.pop() is not _NO_KEY:
                    self.fail(event, 'a mapping key without a value')
                nodes -= 1      # counted at its start
            elif kind is alias_event:
                # The anchored object itself, shared (as PyYAML does): nothing grows.
                value = anchors.get(event.anchor, _NO_KEY)
                if value is _NO_KEY:
                    self.fail(event, f'an alias to an undefined anchor '
                              f'(*{short_repr(event.anchor)[1:-1]})')
            elif kind is document_start:
                documents += 1
                if documents > 1:
                    self.fail(event, 'a second YAML document (one document per file)')
                continue
            elif kind is stream_end:
                break
            else:
                continue
            nodes += 1
            if nodes > max_nodes:
                self.fail(event, f'more than {max_nodes} YAML nodes')
            if not stack:
                document = value
                continue
            top = stack[-1]
            if type(top) is list:
                top.append(value)
                continue
            key = keys[-1]
            if key is _NO_KEY:
                if isinstance(value, (list, dict)):
                    self.fail(event, 'a sequence or mapping as a mapping key')
                if value in top:
                    self.fail(event, f'a duplicate key {short_repr(value)}')
                keys[-1] = interned.setdefault(value, value) if type(value) is str else value
            else:
                top[key] = value
                keys[-1] = _NO_KEY
        if progress is not None:
            progress(1.0)
        return document


def _yaml_problem(exc):
    mark = getattr(exc, 'problem_mark', None)
    where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
    return f'invalid YAML{where}: {_problem(exc)}'


def load_yaml(text: str, source: str, *, max_depth: int, max_nodes: int, max_number_chars: int,
              progress: Optional[Callable[[float], object]] = None) -> Any:
    """
    Return the one YAML document of `text` as Python objects, within bounds.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Name used in error messages.
    max_depth : int
        Most nested collections (a top-level mapping is level 1).
    max_nodes : int
        Most nodes (scalars, sequences and mappings; an alias counts once).
    max_number_chars : int
        Longest integer or float, characters.
    progress : callable, optional
        Called with the fraction of the text parsed (0..1) every
        :data:`PROGRESS_EVENTS` parser events and with 1.0 at the end; an
        exception it raises ends the load and propagates.

    Returns
    -------
    object
        What ``yaml.safe_load`` returns (None for an empty text).

    Raises
    ------
    ValueError
        Naming `source`, the problem and where: invalid YAML, a bound
        exceeded, a duplicate key, an unsupported tag, an undefined alias, a
        scalar its tag cannot read, more than one document.

    """
    loader = None
    enabled = gc.isenabled()
    gc.disable()
    try:
        # PyYAML's pure-Python reader checks the characters here already.
        loader = _PARSER(text)
        builder = _Builder(source, max_depth, max_nodes, max_number_chars)
        return builder.build(loader, len(text), progress)
    except yaml.YAMLError as exc:
        raise ValueError(f'{source}: {_yaml_problem(exc)}') from None
    finally:
        if enabled:
            gc.enable()
        if loader is not None:
            loader.dispose()
