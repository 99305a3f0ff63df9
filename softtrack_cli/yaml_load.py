"""Reading a YAML config safely: bounded size, no duplicate keys.

``yaml.safe_load`` builds no objects but the plain ones, yet two things pass it silently:

- **aliases that multiply**: ten lines of anchors, each a list of nine aliases of the one
  before, stand for 9⁹ strings; PyYAML shares them, but validation walks (and copies) every
  one, for gigabytes and minutes. A document is refused when its expanded size (every node
  counted each time an alias repeats it) is above :data:`MAX_EXPANDED_NODES`, or when an
  alias refers to a node that contains it;
- **a duplicate key**: YAML keeps the last value and drops the first without a word. A key
  given twice in one mapping is refused with both lines (a merge key ``<<`` may still be
  overridden: that is what it is for).

Both are found on the composed node graph, before any Python object is built.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

#: Largest document, counted in nodes (scalars, lists, mappings) with every alias expanded.
#: A config has a few hundred; the longest list one needs (the node indices of a fixed face
#: of a large mesh) has thousands. A million takes about a second to validate, while a
#: ten-line alias bomb expands to 10⁹.
MAX_EXPANDED_NODES: int = 1_000_000

#: Largest config file, bytes (a config is a few kB; anything this large is not one).
MAX_CONFIG_BYTES: int = 16 * 2**20

_MERGE_TAG = "tag:yaml.org,2002:merge"


def _key_text(node: yaml.Node) -> str:
    return str(node.value) if isinstance(node, yaml.ScalarNode) else f"<{node.id}>"


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _check(root: yaml.Node, source: str) -> None:
    """Refuse duplicate keys, recursive aliases and an expanded size above the limit."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def where(path: tuple[str, ...]) -> str:
        return " -> ".join(path) if path else "(top level)"

    def size(node: yaml.Node, path: tuple[str, ...]) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise ConfigError(f"{source}: line {_line(node)}: [{where(path)}] an alias refers to a node that "
                              "contains it (a recursive document)")
        if isinstance(node, yaml.ScalarNode):
            sizes[key] = 1
            return 1
        open_nodes.add(key)
        total = 1
        if isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                total += size(item, path[:-1] + (f"{path[-1]}[{i}]",) if path else (f"[{i}]",))
                if total > MAX_EXPANDED_NODES:
                    break
        else:
            seen: dict[str, yaml.Node] = {}
            for key_node, value_node in node.value:
                if key_node.tag != _MERGE_TAG and isinstance(key_node, yaml.ScalarNode):
                    name = _key_text(key_node)
                    if name in seen:
                        raise ConfigError(
                            f"{source}: line {_line(key_node)}: [{where(path)}] duplicate key '{name}' (first at line "
                            f"{_line(seen[name])}): YAML would keep the last value and drop the first; give it once")
                    seen[name] = key_node
                total += size(key_node, path) + size(value_node, path + (_key_text(key_node),))
                if total > MAX_EXPANDED_NODES:
                    break
        open_nodes.discard(key)
        if total > MAX_EXPANDED_NODES:
            raise ConfigError(
                f"{source}: line {_line(node)}: [{where(path)}] the document expands to more than "
                f"{MAX_EXPANDED_NODES:,} values (aliases repeating aliases?); a config is a few hundred")
        sizes[key] = total
        return total

    size(root, ())


def load_yaml(text: str, source: str) -> Any:
    """Parse one YAML document with :func:`yaml.safe_load`'s types, refusing duplicate keys,
    recursive aliases and documents that expand beyond :data:`MAX_EXPANDED_NODES`.

    Parameters
    ----------
    text : str
        The document.
    source : str
        Where it comes from (a path), for the messages.

    Raises
    ------
    ConfigError
        Bad YAML (with its line and column), a duplicate key, a recursive alias, or a
        document too large.
    """
    loader = yaml.SafeLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        _check(root, source)
        return loader.construct_document(root)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{source}: not valid YAML{where}: {getattr(exc, 'problem', None) or exc}") from None
    except RecursionError:
        raise ConfigError(f"{source}: the YAML is nested too deeply to be a config") from None
    finally:
        loader.dispose()


def load_yaml_file(path: Path) -> Any:
    """:func:`load_yaml` of a file (UTF-8, at most :data:`MAX_CONFIG_BYTES`).

    Raises
    ------
    ConfigError
        Missing, a folder, too large, unreadable, not UTF-8, or refused by :func:`load_yaml`.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a config file (give the YAML file, e.g. {path}/robot.yaml)")
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        n_bytes = path.stat().st_size
        if n_bytes > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: {n_bytes / 2**20:.0f} MB is not a config (at most "
                              f"{MAX_CONFIG_BYTES // 2**20} MB; a config is a few kB)")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the config: {exc}") from None
    return load_yaml(text, str(path))
