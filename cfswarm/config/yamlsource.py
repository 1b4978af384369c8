"""Safe YAML loading that keeps the line of every key, and reports duplicate keys.

The document is composed with PyYAML's ``SafeLoader`` (no Python tags) and converted by hand, so
each mapping key and sequence item is known by its path, e.g. ``("drones", 2, "uri")``. Mappings
become ``dict``, sequences ``tuple`` (the models are strict, and read sequences as tuples).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from cfswarm.errors import ConfigProblem

KeyPath = tuple[str | int, ...]

_MAP = "tag:yaml.org,2002:map"
_SEQ = "tag:yaml.org,2002:seq"
_MERGE = "tag:yaml.org,2002:merge"


def format_path(path: Sequence[str | int]) -> str:
    """``("drones", 2, "uri")`` → ``"drones[2].uri"``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


@dataclass
class YamlDocument:
    """Plain data of one YAML document, with the 1-based line of each key path."""

    file: str
    data: Any
    lines: dict[KeyPath, int] = field(default_factory=dict)

    def line_of(self, path: Sequence[str | int]) -> int | None:
        """Line of ``path``, or of its nearest ancestor that exists in the file."""
        key = tuple(path)
        while key:
            if key in self.lines:
                return self.lines[key]
            key = key[:-1]
        return self.lines.get((), None)

    def problem(self, path: Sequence[str | int], message: str) -> ConfigProblem:
        return ConfigProblem(self.file, self.line_of(path), format_path(path), message)


def load_yaml(text: str, file: str) -> tuple[YamlDocument, list[ConfigProblem]]:
    """Parse ``text`` (named ``file`` in messages). Returns the document and the problems found.

    A syntax error leaves ``data`` as None; duplicate or non-string keys are reported and the
    first occurrence kept, so the caller can go on validating the rest.
    """
    loader = yaml.SafeLoader(text)
    doc = YamlDocument(file=file, data=None)
    problems: list[ConfigProblem] = []
    try:
        node = loader.get_single_node()
        if node is not None:
            doc.lines[()] = node.start_mark.line + 1
            doc.data = _convert(loader, node, (), doc, problems)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        what = " ".join(part for part in (exc.context, exc.problem) if part)
        problems.append(ConfigProblem(file, line, "", f"not valid YAML: {what}"))
        doc.data = None
    except yaml.YAMLError as exc:  # e.g. a reader error on a control character
        problems.append(ConfigProblem(file, None, "", f"not valid YAML: {exc}"))
        doc.data = None
    finally:
        loader.dispose()
    return doc, problems


def _convert(loader: yaml.SafeLoader, node: yaml.Node, path: KeyPath, doc: YamlDocument,
             problems: list[ConfigProblem]) -> Any:
    if isinstance(node, yaml.CollectionNode) and node.tag not in (_MAP, _SEQ):
        raise yaml.constructor.ConstructorError(None, None, f"unsupported tag {node.tag!r}",
                                                node.start_mark)
    if isinstance(node, yaml.MappingNode):
        out: dict[str, Any] = {}
        for key_node, value_node in node.value:
            key_line = key_node.start_mark.line + 1
            if key_node.tag == _MERGE:
                problems.append(ConfigProblem(doc.file, key_line, format_path(path),
                                              "YAML merge keys (<<) are not supported; "
                                              "put shared settings under defaults:"))
                continue
            key = loader.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                problems.append(ConfigProblem(doc.file, key_line, format_path(path),
                                              f"key {key!r} must be a string"))
                continue
            child = (*path, key)
            if key in out:
                problems.append(ConfigProblem(
                    doc.file, key_line, format_path(child),
                    f"duplicate key (first given on line {doc.lines[child]})"))
                continue
            doc.lines[child] = key_line
            out[key] = _convert(loader, value_node, child, doc, problems)
        return out
    if isinstance(node, yaml.SequenceNode):
        items = []
        for index, item_node in enumerate(node.value):
            child = (*path, index)
            doc.lines[child] = item_node.start_mark.line + 1
            items.append(_convert(loader, item_node, child, doc, problems))
        return tuple(items)
    return loader.construct_object(node, deep=True)
