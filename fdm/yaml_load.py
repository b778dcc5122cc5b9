"""The one YAML reader of the project: ``yaml.safe_load`` that refuses duplicate keys.

PyYAML keeps the last of two equal keys in a mapping without a word, so a mission with two
``cruise:`` blocks flew the second one. :func:`load_yaml_text` raises a
``yaml.constructor.ConstructorError`` (a ``yaml.YAMLError``, with ``problem`` and
``problem_mark`` like a syntax error) naming the key and its line instead. Merge keys
(``<<: *anchor``) may still be overridden by the mapping's own keys, as YAML intends.
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode

_MERGE_TAG = "tag:yaml.org,2002:merge"


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` whose mappings refuse a key given twice."""

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        """Check the mapping's own keys for duplicates, then construct it as SafeLoader does."""
        seen: dict[Any, int] = {}
        for key_node, _value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first_line = seen.get(key)
            except TypeError:  # unhashable: SafeLoader reports it
                continue
            if first_line is not None:
                raise ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"duplicate key {key!r} (first at line {first_line})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def load_yaml_text(text: str) -> Any:
    """Parse YAML like ``yaml.safe_load``, but a duplicate mapping key is a ``YAMLError``."""
    return yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
