"""Safe YAML reading: one clear error per bad file, no code execution, no alias bombs."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

MAX_FILE_BYTES = 1_000_000
# The size of the document with every alias expanded. Aliases share nodes, so a
# "billion laughs" file is small on disk but explodes when walked; refuse it early.
MAX_EXPANDED_NODES = 100_000


def _expanded_size(root: yaml.Node) -> int:
    memo: dict[int, int] = {}

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in memo:
            return memo[key]
        memo[key] = 1  # guards against recursive aliases
        total = 1
        if isinstance(node, yaml.SequenceNode):
            total += sum(size(child) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            total += sum(size(k) + size(v) for k, v in node.value)
        memo[key] = min(total, MAX_EXPANDED_NODES + 1)
        return memo[key]

    return size(root)


def load_yaml_mapping(path: str | Path, error: Callable[[str, str], Exception]) -> dict[str, Any]:
    """Read ``path`` as a YAML mapping. Raises ``error("", message)`` naming the file."""
    path = Path(path)
    if not path.exists():
        raise error("", f"{path}: no such file")
    if path.is_dir():
        raise error("", f"{path}: is a directory, expected a YAML file")
    if not os.access(path, os.R_OK):
        raise error("", f"{path}: not readable")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise error("", f"{path}: larger than {MAX_FILE_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error("", f"{path}: not UTF-8 text") from None
    if not text.strip():
        raise error("", f"{path}: the file is empty")
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if root is not None and _expanded_size(root) > MAX_EXPANDED_NODES:
            raise error("", f"{path}: too many YAML nodes once aliases are expanded")
        data = yaml.safe_load(text)
    except yaml.constructor.ConstructorError as exc:
        tag = getattr(exc.problem_mark, "line", None)
        line = f" (line {tag + 1})" if tag is not None else ""
        raise error("", f"{path}: YAML tag not allowed{line}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise error("", f"{path}: not valid YAML{line}: {problem}") from None
    if data is None:
        raise error("", f"{path}: the file holds no YAML document")
    if not isinstance(data, dict):
        raise error("", f"{path}: the top level must be a mapping, got {type(data).__name__}")
    for key in data:
        if not isinstance(key, str):
            raise error("", f"{path}: top-level keys must be strings, got {key!r}")
    return data
