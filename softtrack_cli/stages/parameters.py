"""From a library parameter to the config key it came from.

The numerics raise :class:`~softtrack_cli.errors.ParameterError` with their own parameter's
name and know nothing of the config; a stage that passes config values to them says which key
each parameter came from, and the user reads the key::

    with parameter_keys({"target_size": "mesh -> surface -> element_size"}):
        nodes, tets = mesh_surface_file(path, section.element_size)

raises ``[mesh -> surface -> element_size] must be a positive length in m, got -1.0``
(a :class:`~softtrack_cli.errors.ConfigError`, exit 2) where the mesher refused its
``target_size``. A command-line option is named as such (``{"workers": "--workers"}`` gives
``--workers must be an integer ≥ 0, got 'two'``). A parameter the mapping does not name is
left as it is, under its own name (exit 2): a mapping names only the parameters that come
from the config, so that one of a deeper call, such as the sparse ``backend``, is never put
under a key it did not come from.
"""

from __future__ import annotations

import contextlib
from typing import Iterable, Iterator, Mapping

from ..errors import ConfigError, ParameterError


def same_names(section: str, names: Iterable[str]) -> dict[str, str]:
    """The keys of parameters named as the keys of a config section (``same_names("bound",
    ["duration"])`` is ``{"duration": "bound -> duration"}``)."""
    return {name: f"{section} -> {name}" for name in names}


def located(exc: ParameterError, keys: Mapping[str, str]) -> ConfigError | None:
    """The :class:`ConfigError` at the key of ``exc``'s parameter, or None when ``keys`` has none.

    Parameters
    ----------
    exc : ParameterError
    keys : mapping parameter name → config key path (``"mesh -> trunk -> n_radial"``) or
        command-line option (``"--workers"``)
    """
    key = keys.get(exc.name)
    if key is None:
        return None
    if key.startswith("--"):
        return ConfigError(f"{key} {exc.message}")
    return exc.at(key)


@contextlib.contextmanager
def parameter_keys(keys: Mapping[str, str]) -> Iterator[None]:
    """Re-raise a :class:`ParameterError` from the block at its config key (module notes).

    Raises
    ------
    ConfigError
        A ParameterError whose parameter ``keys`` locates.
    ParameterError
        One it does not locate, unchanged.
    """
    try:
        yield
    except ParameterError as exc:
        error = located(exc, keys)
        if error is None:
            raise
        raise error from None
