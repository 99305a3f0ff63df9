"""Artifact codecs: each domain object an artifact stores, to its payload and back.

One pair per object, ``<object>_to_payload`` and ``<object>_from_payload``, in the module of
that object; the stages write and read artifacts through them only, so the layout of each
file (docs/artifacts.md) has one home. A payload is the nested dict
:func:`~softtrack_cli.artifacts.write_artifact` stores and
:meth:`~softtrack_cli.artifacts.Artifact.read_all` gives back; ``from_payload`` takes either
(the storage turns tuples into lists, CSR into CSC and floats into numpy scalars, and the
decoders undo exactly that), so ``from_payload(to_payload(x))`` equals ``x`` field by field.
No arithmetic is done on the way: the numbers are the stored ones, bit for bit.

===================  =======================  ===========================================
object               artifact (entries)       module
===================  =======================  ===========================================
BodyMesh             ``mesh.h5``              :mod:`.mesh`
SampledModel         ``model.h5``             :mod:`.model` (the object: :mod:`.sampled`)
ReducedModel         ``reduced.h5``           :mod:`.reduced`
ImpulsePrefix        ``bound.h5`` (``cable_impulse/*``)   :mod:`.impulse`
ObserverGains        ``observer.h5``          :mod:`.design`
ControllerGains      ``controller.h5``        :mod:`.design`
LoopDesign           the three above          :mod:`.design` (decoder only: it is stored as its parts)
===================  =======================  ===========================================

:func:`.plain.plain` turns numpy values into plain Python ones for the YAML and JSON side
files (``tune.yaml``, ``certificate.yaml``, ``metrics.yaml``).
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping


def entries(artifact: Any, keys: Iterable[str], optional: Iterable[str] = ()) -> dict[str, Any]:
    """The payload entries ``keys`` of an artifact (and those of ``optional`` it has), read
    one by one: a decoder's input without reading the entries it does not use.

    Raises
    ------
    ArtifactError
        A required entry is missing (the message names the stage to run again).
    """
    present = set(artifact.keys())
    out = {key: artifact.read(key) for key in keys}
    out.update({key: artifact.read(key) for key in optional if key in present})
    return out


def as_payload(source: Any) -> Mapping[str, Any]:
    """A payload mapping from a mapping or an :class:`~softtrack_cli.artifacts.Artifact`
    (read whole)."""
    return source if isinstance(source, Mapping) else source.read_all()
