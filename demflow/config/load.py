"""Load a YAML scene into a validated, frozen :class:`~demflow.config.schema.Scene`.

Errors name the file, the line, the key path, what was expected and what was found, and
suggest the near miss for a misspelt key. They are collected and raised together as one
:class:`~demflow.errors.ConfigError` (exit status 2) before anything is written.
"""

from __future__ import annotations

import difflib
import types
import typing
from pathlib import Path

import yaml
from pydantic import BaseModel, ValidationError

from ..errors import ConfigError
from .schema import BRANCH_TAGS, Scene
from .yaml_safe import compose_bounded, construct, decode_scene


def format_path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<top level>"


def _line_index(root) -> dict[tuple, int]:
    """Map each key path of a composed YAML document to its 1-based line number. A node
    reached again through an alias is not walked again (its keys keep their first lines)."""
    index: dict[tuple, int] = {}
    seen: set[int] = set()
    stack = [(root, ())] if root is not None else []
    while stack:
        node, path = stack.pop()
        index.setdefault(path, node.start_mark.line + 1)
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                p = path + (key.value,)
                index[p] = key.start_mark.line + 1
                stack.append((value, p))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                stack.append((item, path + (i,)))
    return index


def _unwrap(annotation):
    """The model class reached through Optional[...], list[...], dict[str, ...]."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            annotation = args[0]
        elif origin in (list, tuple):
            annotation = typing.get_args(annotation)[0]
        elif origin is dict:
            annotation = typing.get_args(annotation)[1]
        else:
            return annotation


def _model_at(loc) -> type[BaseModel] | None:
    """The schema model that holds the keys at ``loc`` (used for near-miss suggestions)."""
    model: typing.Any = Scene
    skip_dict_key = False
    for part in loc:
        if skip_dict_key:
            skip_dict_key = False
            continue
        if isinstance(part, int):
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        field = model.model_fields.get(part)
        if field is None:
            return None
        ann = field.annotation
        if typing.get_origin(ann) is dict or (
                typing.get_origin(ann) in (typing.Union, types.UnionType)
                and any(typing.get_origin(a) is dict for a in typing.get_args(ann))):
            skip_dict_key = True
        model = _unwrap(ann)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _describe_error(err: dict) -> tuple[tuple, str]:
    loc = tuple(p for p in err["loc"] if p not in BRANCH_TAGS)
    kind = err["type"]
    got = err.get("input")
    if kind == "extra_forbidden":
        key = loc[-1]
        parent = _model_at(loc[:-1])
        allowed = sorted(parent.model_fields) if parent else []
        near = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
        hint = f"; did you mean '{near[0]}'?" if near else (
            f"; expected one of {', '.join(allowed)}" if allowed else "")
        return loc, f"unknown key '{key}'{hint}"
    if kind == "missing":
        return loc, "required key is missing"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    msg = msg.replace("Input should be ", "").replace("input should be ", "")
    if kind == "value_error" and isinstance(got, dict):
        # a rule across the keys of a mapping: its message says what is wrong, and the
        # whole mapping repeated after it would bury that
        return loc, msg
    return loc, f"expected: {msg}; got {got!r}"


def parse_scene(text: str, source: str = "<scene>") -> Scene:
    """Validate scene text; raise ConfigError listing every problem."""
    try:
        root = compose_bounded(text, source)
        data = construct(root, source)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark else ""
        raise ConfigError(f"{source}{where}: not valid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of scene keys at the top level; "
                          f"got {type(data).__name__}")
    lines = _line_index(root)
    try:
        scene = Scene.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            loc, what = _describe_error(err)
            # the line of the key, or of the nearest key above it that the file has
            line, up = None, loc
            while line is None and up:
                line = lines.get(tuple(up))
                up = up[:-1]
            where = f"{source}:{line}" if line else source
            problems.append(f"{where}: in key '{format_path(loc)}': {what}")
        raise ConfigError(problems) from None
    _check_references(scene, source, lines)
    return scene


def _check_references(scene: Scene, source: str, lines: dict) -> None:
    """Cross-field rules: every material named must be defined."""
    names = sorted(scene.materials)
    problems = []

    def check(name, loc):
        if name not in scene.materials:
            near = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
            hint = f"; did you mean '{near[0]}'?" if near else f"; defined: {', '.join(names)}"
            line = lines.get(loc)
            where = f"{source}:{line}" if line else source
            problems.append(f"{where}: in key '{format_path(loc)}': unknown material '{name}'{hint}")

    if scene.walls.material is not None:
        check(scene.walls.material, ("walls", "material"))
    for i, src in enumerate(scene.particles):
        if src.lattice is not None:
            check(src.lattice.material, ("particles", i, "lattice", "material"))
        if src.file is not None:
            check(src.file.material, ("particles", i, "file", "material"))
        for k, p in enumerate(src.list or []):
            check(p.material, ("particles", i, "list", k, "material"))
        if src.insert is not None:
            check(src.insert.material, ("particles", i, "insert", "material"))
    if problems:
        raise ConfigError(problems)


def load_scene(path: str | Path) -> tuple[Scene, str]:
    """Read and validate a scene file; return the scene and its text."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: scene file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a scene file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the scene file: {exc.strerror}") from None
    text = decode_scene(raw, str(path))
    return parse_scene(text, str(path)), text
