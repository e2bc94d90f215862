"""YAML documents read with bounds: no alias bomb, no runaway nesting, no duplicate key.

PyYAML's safe loader builds shared objects for aliases, so a "billion laughs" document is
small until something walks it (the line index, the schema validation), and its composer
recurses once per nesting level (a RecursionError past ~1,000 levels). This loader composes
the node graph once, refuses a graph deeper than :data:`MAX_DEPTH` or larger, with every
alias expanded, than :data:`MAX_NODES`, refuses a key given twice in one mapping (YAML 1.2
forbids it; PyYAML keeps the last silently), and only then constructs the Python data.
"""

from __future__ import annotations

import re

import yaml

from ..errors import ConfigError

MAX_DEPTH = 64            # nesting levels of mappings and sequences
MAX_NODES = 2_000_000     # scalars, mappings and sequences, with every alias expanded
MAX_BYTES = 64 * 2**20    # a scene file larger than this is refused before it is parsed


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose composer counts its nesting depth."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise _Refused(f"line {mark.line + 1}: nested more than {MAX_DEPTH} levels deep")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:         # an unhashable key: PyYAML reports it itself
                continue
            if first is not None:
                raise _Refused(f"line {key_node.start_mark.line + 1}: key {key!r} is given "
                               f"twice in one mapping (first at line {first})")
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


# YAML 1.2 floats: PyYAML (YAML 1.1) reads 5.0e6 and 1e-8 as strings, since 1.1 wants a
# dot and a signed exponent; scenes write them as every other tool does
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$"),
    list("-+0123456789."))


class _Refused(Exception):
    pass


def expanded_size(root) -> int:
    """Nodes of the document with every alias expanded (memoised: linear in the graph)."""
    memo: dict[int, int] = {}
    stack = [(root, False)]
    while stack:            # post-order without recursion: the depth is bounded anyway
        node, children_done = stack.pop()
        if id(node) in memo:
            continue
        kids = []
        if isinstance(node, yaml.MappingNode):
            kids = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            kids = list(node.value)
        if children_done:
            memo[id(node)] = min(1 + sum(memo[id(k)] for k in kids), 10 * MAX_NODES)
        else:
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in memo)
    return memo[id(root)]


def compose_bounded(text: str, source: str):
    """The node graph of ``text``, checked against the bounds (ConfigError naming source)."""
    loader = _BoundedLoader(text)
    try:
        root = loader.get_single_node()
    except _Refused as exc:
        raise ConfigError(f"{source}: refused: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: refused: nested too deeply") from None
    finally:
        loader.dispose()
    if root is not None:
        size = expanded_size(root)
        if size > MAX_NODES:
            raise ConfigError(f"{source}: refused: the document expands to more than "
                              f"{MAX_NODES:,} YAML nodes (aliases of aliases?); a scene this "
                              f"large should list its particles in a file (particles: "
                              f"[{{file: ...}}])")
    return root


def construct(root, source: str):
    """Python data of a checked node graph (duplicate keys refused)."""
    if root is None:
        return None
    loader = _BoundedLoader("")
    try:
        return loader.construct_document(root)
    except _Refused as exc:
        raise ConfigError(f"{source}: refused: {exc}") from None
    finally:
        loader.dispose()


def decode_scene(raw: bytes, source: str) -> str:
    """Scene bytes as text: UTF-8 (a BOM allowed), bounded in size."""
    if len(raw) > MAX_BYTES:
        raise ConfigError(f"{source}: refused: {len(raw):,} bytes, more than the "
                          f"{MAX_BYTES:,} a scene file may hold; list particles in a file")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text (byte {exc.start}: "
                          f"{raw[exc.start:exc.start + 1]!r}); save the scene as UTF-8") from None
