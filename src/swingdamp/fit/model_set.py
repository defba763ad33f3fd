"""The fitted models a mission flies with, keyed by (kind, axis): :class:`ModelSet`.

Each kind has a first axis (the first the identification excited, the one whose model file has
no axis suffix): an axis without a model of its own flies that one (the vehicle is symmetric).
Built in one place whatever the models come from: a fit (:meth:`ModelSet.add`), model files
(:meth:`ModelSet.load`, ``swingdamp fly --model`` and a run folder) or a plain mapping
``{ModelKind: model}`` (:meth:`ModelSet.of`).
"""

from __future__ import annotations

import enum
from pathlib import Path

from swingdamp.fit.model import LinearModel, ModelFileError, ModelKind


class Axis(str, enum.Enum):
    """A horizontal axis of the local NED frame a model was identified on."""

    N = "N"
    E = "E"


class DuplicateModel(ValueError):
    """A second model of one kind for one axis."""


class ModelSet:
    """Fitted models keyed by (:class:`ModelKind`, :class:`Axis`); picklable (built in a worker)."""

    def __init__(self) -> None:
        self._models: dict[tuple[ModelKind, Axis], LinearModel] = {}
        self._first: dict[ModelKind, Axis] = {}  # each kind's first identified axis
        self._sources: dict[tuple[ModelKind, Axis], object] = {}  # the file each came from, if any

    @classmethod
    def of(cls, models) -> "ModelSet":
        """``models`` as a set: a ModelSet itself, None (empty) or ``{ModelKind: model}`` (each
        on its own axis, the first of its kind)."""
        if isinstance(models, ModelSet):
            return models
        out = cls()
        for m in (models or {}).values():
            out.add(m)
        return out

    @classmethod
    def load(cls, paths) -> "ModelSet":
        """The set of the model files ``paths`` (:class:`swingdamp.fit.model.ModelFileError`
        for one that cannot be read, :class:`DuplicateModel` for a second of a kind and axis):
        each kind's first file is its first axis."""
        out = cls()
        for p in paths:
            out.add(LinearModel.load(p), source=p)
        return out

    @classmethod
    def load_run_folder(cls, folder: Path) -> "ModelSet":
        """The ``model-*.json`` a mission left in ``folder`` (``model-METHOD.json``; on a
        kind's second axis ``model-METHOD-AXIS.json``): a file ``*-N.json``/``*-E.json`` holds a
        kind's second axis, any other its first; a file that cannot be read is left out, a later
        one of a kind and axis replaces an earlier one."""
        out = cls()
        for p in sorted(Path(folder).glob("model-*.json")):
            try:
                m = LinearModel.load(p)
            except ModelFileError:
                continue
            out.add(m, first=not p.stem.endswith(("-N", "-E")), source=p, replace=True)
        return out

    def add(self, model: LinearModel, first: bool | None = None, source=None, replace: bool = False) -> None:
        """Hold ``model`` under (its kind, its axis); ``first``: it is its kind's first axis
        (default: when it is the first of its kind); ``source``: the file it came from."""
        key = (ModelKind(model.kind), Axis(model.axis or "N"))
        if key in self._models and not replace:
            where = f"{source}: " if source is not None else ""
            raise DuplicateModel(f"{where}a second {key[0].value} model for axis {key[1].value} "
                                 f"(give at most one per kind and axis)")
        self._models[key] = model
        self._sources[key] = source
        if first or (first is None and key[0] not in self._first):
            self._first[key[0]] = key[1]

    def files(self) -> dict[str, str]:
        """label -> the file name each model was loaded from (the models that came from files)."""
        return {self.label(*k): Path(src).name for k, src in self._sources.items() if src is not None}

    def get(self, kind: ModelKind, axis: Axis | str | None = None) -> LinearModel | None:
        """The model of ``kind`` identified on ``axis``; without ``axis``, its first axis's."""
        if axis is None:
            axis = self._first.get(ModelKind(kind))
            if axis is None:
                return None
        return self._models.get((ModelKind(kind), Axis(axis)))

    def for_axis(self, kind: ModelKind, axis: Axis | str) -> tuple[LinearModel | None, bool]:
        """(the model ``axis`` flies of ``kind``, whether it was identified on that axis): its own,
        else the kind's first axis's."""
        own = self.get(kind, axis)
        if own is not None:
            return own, True
        return self.get(kind), False

    def label(self, kind: ModelKind, axis: Axis | str) -> str:
        """The key of the model's fit summary (summary.json ``fits``): the kind's value on its
        first axis, ``kind/axis`` on a second."""
        kind, axis = ModelKind(kind), Axis(axis)
        return kind.value if self._first.get(kind) is axis else f"{kind.value}/{axis.value}"

    def first_models(self) -> list[LinearModel]:
        """Each kind's first axis's model, by kind (delay, physical)."""
        return [m for k in sorted(self._first, key=lambda k: k.value) if (m := self.get(k)) is not None]

    def items(self) -> list[tuple[str, LinearModel]]:
        """(label, model) for every model: the first axes' by kind, then the second axes'."""
        keys = sorted(self._models, key=lambda k: (self._first.get(k[0]) is not k[1], k[0].value, k[1].value))
        return [(self.label(*k), self._models[k]) for k in keys]

    def __len__(self) -> int:
        return len(self._models)

    def __contains__(self, kind: ModelKind) -> bool:
        return self.get(kind) is not None

    def __repr__(self) -> str:
        return f"ModelSet({', '.join(f'{lbl}: {m.method}' for lbl, m in self.items())})"
