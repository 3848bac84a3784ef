"""Marker sets: which marker carries which anatomical landmark, and the method that goes with it.

The built-in sets (Plug-in Gait, the OpenSim gait model, Stanford / Rajagopal 2016, the MoCap
Toolbox's, CAST clusters) are data, in ``config/marker_sets.yaml`` (loaded once, with the
landmark vocabulary).  A user-written YAML with one set under ``marker_set:`` describes any other
(``config/marker_set_example.yaml``).  :func:`recognise` picks the set whose marker names a file
carries; :meth:`SetMatch.aliases` maps the file's labels onto the canonical landmark labels the
rest of the package reads (Plug-in Gait spelling: side letter + landmark, ``LKNE``, ``RANM``,
``SACR``), so events, the vertical axis and the joint-centre methods see one vocabulary.

Core module: no rclpy; no numbers, only names.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from knee_mocap.errors import ConfigError

SIDES: tuple[str, ...] = ('left', 'right')
#: side letter substituted for ``{S}`` in a label, and the prefix of the canonical label.
SIDE_LETTER: dict[str, str] = {'left': 'L', 'right': 'R'}
#: joint-centre methods (knee_mocap.angles) a set can name.
SET_METHODS: tuple[str, ...] = ('pig', 'midpoint', 'three_point')
#: landmarks each method needs on a side, besides a hip point (:data:`HIP_LANDMARKS`).
METHOD_LANDMARKS: dict[str, tuple[str, ...]] = {
    'pig': ('ASI', 'THI', 'KNE', 'TIB', 'ANK'),
    'midpoint': ('KNE', 'KNM', 'ANK', 'ANM'),
    'three_point': ('KNE', 'ANK'),
}
#: the hip point of each method, in order of preference: a landmark, or 'pelvis' (a regression
#: from ASI + PSI/SACR: Davis for pig, Harrington 2007 otherwise).
HIP_LANDMARKS: dict[str, tuple[str, ...]] = {
    'pig': ('pelvis',),
    'midpoint': ('HJC', 'pelvis'),
    'three_point': ('HIP', 'HJC', 'pelvis'),
}
#: the key of a user-written set file.
USER_SET_KEY = 'marker_set'


def _config_path() -> Path:
    from knee_mocap.recording import config_dir
    return config_dir() / 'marker_sets.yaml'


@dataclass(frozen=True)
class Landmark:
    """One entry of the landmark vocabulary."""

    name: str
    title: str
    segment: str   # pelvis, thigh, shank, foot
    sided: bool = True


def canonical(landmark: str, side: str) -> str:
    """The package's label of a landmark on a side: ``LKNE``, ``RANM``; ``SACR`` has no side."""
    lm = vocabulary()[landmark]
    return landmark if not lm.sided else SIDE_LETTER[side] + landmark


@dataclass(frozen=True)
class MarkerSet:
    """A marker set: for each landmark and side the candidate labels (first found is used)."""

    name: str
    title: str
    method: str
    landmarks: Mapping[str, Mapping[str, tuple[str, ...]]]   # landmark -> side -> labels
    clusters: Mapping[str, Mapping[str, tuple[str, ...]]] = field(default_factory=dict)
    reference: str = ''
    source: str = ''   # the file it was read from
    builtin: bool = False   # one of config/marker_sets.yaml

    def labels(self, landmark: str, side: str) -> tuple[str, ...]:
        """Candidate labels of ``landmark`` on ``side`` (empty if the set has none)."""
        return self.landmarks.get(landmark, {}).get(side, ())

    def cluster(self, segment: str, side: str) -> tuple[str, ...]:
        """The technical (cluster) markers of ``segment`` on ``side``."""
        return self.clusters.get(segment, {}).get(side, ())

    def describe(self) -> str:
        """One line: name, title and where it was defined."""
        where = '' if self.builtin or not self.source else f' ({self.source})'
        return f"'{self.name}' ({self.title}){where}"


@dataclass(frozen=True)
class SetMatch:
    """A marker set matched against a file's labels."""

    marker_set: MarkerSet
    found: Mapping[tuple[str, str], str]          # (landmark, side) -> the file's label
    cluster_found: Mapping[tuple[str, str], tuple[str, ...]]   # (segment, side) -> labels
    n_matched: int                                 # distinct labels of the set in the file

    def aliases(self) -> dict[str, str]:
        """``file label -> canonical label`` for the landmarks found (for ``LabelDict``)."""
        out = {}
        for (lm, side), label in self.found.items():
            can = canonical(lm, side)
            if label.casefold() != can.casefold():
                out[label] = can
        return out


def _labels(value: Any, where: str, source: str) -> dict[str, tuple[str, ...]]:
    """Labels of one landmark: ``'x'``, ``['x', 'y']`` or ``{left: ..., right: ...}``."""
    def as_tuple(v: Any, w: str) -> tuple[str, ...]:
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, list) or not items or not all(
                isinstance(s, str) and s.strip() for s in items):
            raise ConfigError(f"{source}: field '{w}' must be a marker label or a list of labels")
        return tuple(s.strip() for s in items)

    if isinstance(value, Mapping):
        bad = sorted(set(value) - set(SIDES))
        if bad:
            raise ConfigError(f"{source}: field '{where}.{bad[0]}': sides are left and right")
        return {side: as_tuple(value[side], f'{where}.{side}') for side in SIDES if side in value}
    templates = as_tuple(value, where)
    return {side: tuple(t.replace('{S}', SIDE_LETTER[side]) for t in templates) for side in SIDES}


def _parse_set(name: str, data: Any, source: str, where: str, builtin: bool = False
               ) -> MarkerSet:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: field '{where}' must be a mapping")
    known = {'name', 'title', 'reference', 'method', 'landmarks', 'clusters'}
    bad = sorted(set(data) - known)
    if bad:
        raise ConfigError(f"{source}: unknown field '{where}.{bad[0]}'"
                          f" (fields: {', '.join(sorted(known))})")
    method = data.get('method')
    if method not in SET_METHODS:
        raise ConfigError(f"{source}: field '{where}.method' must be one of"
                          f" {', '.join(SET_METHODS)}, got {method!r}")
    lms = data.get('landmarks')
    if not isinstance(lms, Mapping) or not lms:
        raise ConfigError(f"{source}: field '{where}.landmarks' must map landmarks to markers")
    vocab = vocabulary()
    landmarks: dict[str, dict[str, tuple[str, ...]]] = {}
    for lm, value in lms.items():
        if lm not in vocab:
            raise ConfigError(f"{source}: unknown landmark '{where}.landmarks.{lm}'"
                              f" (landmarks: {', '.join(vocab)})")
        landmarks[str(lm)] = _labels(value, f'{where}.landmarks.{lm}', source)
    clusters: dict[str, dict[str, tuple[str, ...]]] = {}
    raw_clusters = data.get('clusters') or {}
    if not isinstance(raw_clusters, Mapping):
        raise ConfigError(f"{source}: field '{where}.clusters' must map segments to markers")
    segments = {lm.segment for lm in vocab.values()}
    for seg, value in raw_clusters.items():
        if seg not in segments or seg == 'pelvis':
            raise ConfigError(f"{source}: unknown segment '{where}.clusters.{seg}'"
                              " (segments: thigh, shank, foot)")
        clusters[str(seg)] = _labels(value, f'{where}.clusters.{seg}', source)
    ms = MarkerSet(name=str(data.get('name') or name), title=str(data.get('title') or name),
                   method=str(method), landmarks=landmarks, clusters=clusters,
                   reference=str(data.get('reference') or ''), source=source, builtin=builtin)
    check_set(ms, where)
    return ms


def check_set(ms: MarkerSet, where: str) -> None:
    """A set must name every landmark its method needs and a hip point (error names the first
    missing landmark)."""
    for lm in METHOD_LANDMARKS[ms.method]:
        if lm not in ms.landmarks:
            raise ConfigError(f"{ms.source}: marker set '{ms.name}' (method {ms.method}) has no"
                              f" landmark {lm} ({vocabulary()[lm].title}); add"
                              f" '{where}.landmarks.{lm}'")
    hips = HIP_LANDMARKS[ms.method]
    has_pelvis = 'ASI' in ms.landmarks and ('PSI' in ms.landmarks or 'SACR' in ms.landmarks)
    if not any(h in ms.landmarks for h in hips if h != 'pelvis') and not (
            'pelvis' in hips and has_pelvis):
        names = ' or '.join([h for h in hips if h != 'pelvis'] + ['ASI with PSI or SACR'])
        raise ConfigError(f"{ms.source}: marker set '{ms.name}' (method {ms.method}) has no hip"
                          f" point: add '{where}.landmarks' {names}")


@lru_cache(maxsize=1)
def _config() -> dict[str, Any]:
    path = _config_path()
    with open(path, encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict) or 'landmarks' not in data or 'marker_sets' not in data:
        raise ConfigError(f"{path}: expected the fields 'landmarks' and 'marker_sets'")
    return data


@lru_cache(maxsize=1)
def vocabulary() -> dict[str, Landmark]:
    """The landmark vocabulary of ``config/marker_sets.yaml`` (name -> :class:`Landmark`)."""
    out = {}
    for name, d in _config()['landmarks'].items():
        out[str(name)] = Landmark(str(name), str(d['title']), str(d['segment']),
                                  bool(d.get('sided', True)))
    return out


@lru_cache(maxsize=1)
def builtin_sets() -> dict[str, MarkerSet]:
    """The built-in marker sets, by name, in the order of ``config/marker_sets.yaml``."""
    src = str(_config_path())
    return {str(name): _parse_set(str(name), d, src, f'marker_sets.{name}', builtin=True)
            for name, d in _config()['marker_sets'].items()}


def load_marker_set(path: str | Path) -> MarkerSet:
    """A user-written marker set (``marker_set:`` mapping, format of config/marker_sets.yaml)."""
    from knee_mocap.recording import read_config_yaml

    path = Path(path)
    data = read_config_yaml(path)
    if not isinstance(data, Mapping) or USER_SET_KEY not in data:
        raise ConfigError(f"{path}: field '{USER_SET_KEY}' missing (a marker set file holds one"
                          " set under 'marker_set:', see config/marker_set_example.yaml)")
    return _parse_set(path.stem, data[USER_SET_KEY], str(path), USER_SET_KEY)


def resolve_marker_set(spec: str | Path | MarkerSet | None) -> MarkerSet | None:
    """A built-in set by name, a user set file by path, a :class:`MarkerSet` as is, or None."""
    if spec is None or isinstance(spec, MarkerSet):
        return spec
    sets = builtin_sets()
    if isinstance(spec, str) and spec in sets:
        return sets[spec]
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(f"marker set '{spec}': neither a built-in set"
                          f" ({', '.join(sets)}) nor a file")
    return load_marker_set(path)


def match(ms: MarkerSet, names: Iterable[str]) -> SetMatch:
    """Which of the set's labels the file carries."""
    present = {n.casefold(): n for n in names}
    found: dict[tuple[str, str], str] = {}
    labels: set[str] = set()
    for lm, per_side in ms.landmarks.items():
        for side, cands in per_side.items():
            hit = next((present[c.casefold()] for c in cands if c.casefold() in present), None)
            if hit is not None:
                found[(lm, side)] = hit
                labels.add(hit.casefold())
    clusters: dict[tuple[str, str], tuple[str, ...]] = {}
    for seg, per_side in ms.clusters.items():
        for side, cands in per_side.items():
            hits = tuple(present[c.casefold()] for c in cands if c.casefold() in present)
            clusters[(seg, side)] = hits
            labels.update(h.casefold() for h in hits)
    return SetMatch(ms, found, clusters, len(labels))


def recognise(names: Iterable[str], spec: str | Path | MarkerSet | None = None
              ) -> SetMatch | None:
    """The set ``spec`` names (matched against ``names``), else the built-in set with the most
    of its labels among ``names`` (the first in config order on a tie); None if none has any."""
    names = list(names)
    chosen = resolve_marker_set(spec)
    if chosen is not None:
        return match(chosen, names)
    best: SetMatch | None = None
    for ms in builtin_sets().values():
        m = match(ms, names)
        if m.n_matched and (best is None or m.n_matched > best.n_matched):
            best = m
    return best
