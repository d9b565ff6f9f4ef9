"""What a sweep runs: every (source, sequence, method, setting) cut into batches of snippets, checked up front so
that bad names, folders or predictions fail before any long work starts."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

from ..config import Config
from ..datasets import open_dataset
from ..errors import ConfigError
from ..evaluation.protocols import Method, Protocol, Scoring, scoring_of
from ..evaluation.snippets import make_snippets
from ..frontend.settings import Setting
from ..predictors import make_predictor, predictor_params
from ..validation import unique_names
from .layout import method_label, safe_name


@dataclass(frozen=True)
class Source:
    """One dataset folder and how it is read and run."""

    root: str  # dataset folder
    kind: str | None  # reader kind (None: detected)
    config: Config  # the resolved configuration for this source
    predictor: str  # predictor spec (simulated, files:DIR, sensor, network:CKPT, constant:METRES, multiview:PREDICTOR)
    sequences: tuple[str, ...] = ()  # the sequences to run (empty: all)
    label: str = ""  # a short name for messages (default: the folder)

    @property
    def size(self) -> tuple[int, int] | None:
        d = self.config.dataset
        return None if d.height is None else (int(d.height), int(d.width))


@dataclass(frozen=True)
class Unit:
    """One batch of work: snippets ``starts`` (each ``length`` frames) of one sequence, one method and setting."""

    source: int  # index into the sweep's sources
    protocol: Scoring
    dataset: str  # the source's label
    sequence: str
    method: Method
    setting: Setting | None  # the front-end's setting, None for a baseline
    length: int  # frames per snippet (the whole sequence for the sequence protocol)
    starts: tuple[int, ...] = field(default_factory=tuple)

    @property
    def key(self) -> str:
        """A file-name-safe name, unique within a run."""
        where = f"{self.protocol}__{safe_name(self.dataset)}__{safe_name(self.sequence)}"
        return f"{where}__{method_label(self.method, self.setting)}__{self.starts[0]:06d}"


def parse_methods(spec: str) -> list[Method]:
    """A comma-separated method list, checked (ConfigError naming an unknown one; a repeat warns)."""
    names = [m.strip() for m in spec.split(",") if m.strip()]
    valid = ", ".join(Method.values())
    if not names:
        raise ConfigError(f"no method given (valid: {valid})")
    for m in names:
        if m not in Method.values():
            raise ConfigError(f"unknown method {m!r} (valid: {valid})")
    return [Method(m) for m in unique_names(names, "method", spec)]


def parse_sequences(spec: str | None) -> tuple[str, ...]:
    """'09,10' -> ('09', '10'); None or '' -> () (all); a repeat warns."""
    if not spec:
        return ()
    return tuple(unique_names([s.strip() for s in spec.split(",") if s.strip()], "sequence", spec))


def _sequence_names(src: Source, ds) -> list[str]:
    """The sequences of ``src`` to run: those it names (ConfigError on one the dataset ``ds`` lacks), else all."""
    names = list(src.sequences) or ds.sequence_names
    for n in names:
        if n not in ds.sequence_names:
            raise ConfigError(f"{src.root}: no sequence {n!r} (found: {', '.join(ds.sequence_names) or 'none'})")
    return names


def _snippet_batches(seq, length: int, ev) -> list[tuple[int, ...]]:
    """The start frames of ``seq``'s snippets of ``length`` frames (``ev.snippet_stride`` apart), cut into batches of
    ``ev.batch_size``; [] when no snippet fits."""
    starts = [s.start for s in make_snippets(seq, length, ev.snippet_stride)]
    if not starts:
        return []
    bs = ev.batch_size
    return [tuple(starts[i : i + bs]) for i in range(0, len(starts), bs)]


def plan_units(sources: list[Source], settings: list[Setting], methods: list[Method], protocol: Protocol,
               snippet_length: int | None = None) -> list[Unit]:
    """Every unit of work, in a fixed order; opens each source (DataError on a bad folder, ConfigError on an unknown
    sequence) and checks its predictor against every sequence (e.g. a predictions folder missing frames)."""
    units: list[Unit] = []
    too_short: list[str] = []  # "name (N frames)" of sequences no snippet fits in
    no_gt: list[str] = []  # "label/name" of sequences without ground-truth poses
    for si, src in enumerate(sources):
        ds = open_dataset(src.root, kind=src.kind, size=src.size)
        names = _sequence_names(src, ds)
        ev = src.config.evaluation
        L = int(snippet_length or ev.snippet_length)
        label = src.label or str(src.root)
        for name in names:
            seq = ds.sequence(name)
            if Method.FRONTEND in methods:  # checks every frame can be served
                make_predictor(src.predictor, seq, params=predictor_params(src.predictor, src.config.predictor))
            if protocol == Protocol.SEQUENCE:
                starts_batches = [(0,)]
                length = len(seq)
            else:
                starts_batches = _snippet_batches(seq, L, ev)
                if not starts_batches:
                    too_short.append(f"{label}/{name} has {len(seq)} frames, a snippet {L}")
                    continue
                length = L
            if seq.poses is None:
                no_gt.append(f"{label}/{name}")
            proto = scoring_of(protocol, length)
            for batch in starts_batches:  # batch-major: the settings of a batch share its keyframe predictions
                for method in methods:
                    for setting in (settings if method == Method.FRONTEND else [None]):
                        units.append(Unit(si, proto, label, name, method, setting, length, batch))
    _check_planned(units, too_short, no_gt)
    return units


def _check_planned(units: list[Unit], too_short: list[str], no_gt: list[str]) -> None:
    """ConfigError when no snippet fits anywhere; else a UserWarning naming the sequences skipped (``too_short``)
    and one naming those run without ground-truth poses (``no_gt``: tracked and written, not scored)."""
    if too_short and not units:
        raise ConfigError(f"no snippet fits in any sequence: {'; '.join(too_short)} (snippets are valid frames in "
                          "a row: frames without a ground-truth pose break them): use a shorter --snippet-length")
    if too_short:
        warnings.warn(f"no snippet fits in {'; '.join(too_short)}: skipped", UserWarning, stacklevel=3)
    if no_gt and units:
        warnings.warn(f"{', '.join(no_gt)}: no ground-truth poses, so {'its' if len(no_gt) == 1 else 'their'} "
                      "snippets are tracked and written (snippets.csv, trajectories/) but not scored: no ATE, "
                      "'no GT' in the tables", UserWarning, stacklevel=3)


__all__ = ["Source", "Unit", "parse_methods", "parse_sequences", "plan_units"]
