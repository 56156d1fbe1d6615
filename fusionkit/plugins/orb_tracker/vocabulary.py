"""Place recognition: a vocabulary tree of binary words over ORB descriptors, and a keyframe database.

The vocabulary (the idea of Nister & Stewenius's vocabulary tree and of Galvez-Lopez & Tardos's bags
of binary words) is a tree of branching ``k`` and depth ``L``, trained offline by hierarchical
k-majority clustering: at each node the descriptors are split into ``k`` clusters by Hamming distance
(k-means++ seeding), each cluster centre being the bitwise majority of its members.  The leaves are
the words.  A descriptor's word is found by descending from the root to the nearest child at every
level (``L * k`` Hamming distances).  Each word has an idf weight ``log(N / n_w)`` (``N`` training
images, ``n_w`` of them containing the word).

An image becomes a bag-of-words vector: tf-idf weights (``n_w,image / n_image * idf_w``), normalised
to unit L1 norm, stored as sorted word ids and weights.  Two vectors are compared by the L1 score
``s = 1 - |v - w|_1 / 2``, in [0, 1], which for unit-L1 non-negative vectors is ``sum_w min(v_w, w_w)``
over the words they share.

:class:`KeyframeDatabase` is the inverted index (word -> keyframes containing it) that yields loop and
relocalization candidates: keyframes sharing enough words are scored, and scores are accumulated over
each candidate's covisible neighbours so that a place seen by a consistent group of keyframes wins.

The shipped vocabulary ``data/orb_vocabulary.npz`` is trained by
``python -m fusionkit.plugins.orb_tracker.train_vocabulary`` (see that module for the frames used).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fusionkit.errors import InputError
from fusionkit.plugins.orb_tracker.features import hamming

__all__ = ["BowVector", "KeyframeDatabase", "Vocabulary", "default_vocabulary", "train_vocabulary"]

FORMAT = "fusionkit-orb-vocabulary"
VERSION = 1
_DEFAULT_FILE = "orb_vocabulary.npz"

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class BowVector:
    """A sparse bag-of-words vector: sorted word ids and their tf-idf weights (unit L1 norm)."""

    words: NDArray[np.int64]
    weights: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.words)

    def score(self, other: BowVector) -> float:
        """L1 score ``1 - |v - w|_1 / 2`` in [0, 1] (1: the same bag)."""
        _, ia, ib = np.intersect1d(self.words, other.words, assume_unique=True, return_indices=True)
        return float(np.minimum(self.weights[ia], other.weights[ib]).sum())


class Vocabulary:
    """A trained vocabulary tree (flat arrays: node descriptors and each node's children)."""

    def __init__(self, centres: U8, children: NDArray[np.int32], word_of_node: NDArray[np.int32],
                 idf: NDArray[np.float64], k: int, depth: int, info: dict[str, object] | None = None) -> None:
        self.centres = np.ascontiguousarray(centres, dtype=np.uint8)  # (n_nodes, 32); node 0 is the root
        self.children = np.asarray(children, dtype=np.int32)  # (n_nodes, k), -1: none
        self.word_of_node = np.asarray(word_of_node, dtype=np.int32)  # (n_nodes,), -1: not a leaf
        self.idf = np.asarray(idf, dtype=np.float64)  # (n_words,)
        self.k = int(k)
        self.depth = int(depth)
        self.info = dict(info or {})

    @property
    def n_words(self) -> int:
        return len(self.idf)

    # ---- lookup
    def words(self, desc: U8) -> NDArray[np.int64]:
        """The word of each descriptor (N, 32) -> (N,)."""
        desc = np.ascontiguousarray(desc, dtype=np.uint8)
        n = len(desc)
        node = np.zeros(n, dtype=np.int64)
        for _ in range(self.depth):
            kids = self.children[node]  # (N, k)
            inner = (kids >= 0).any(axis=1)
            if not inner.any():
                break
            safe = np.where(kids >= 0, kids, 0)
            d = hamming(desc[:, None, :], self.centres[safe])
            d = np.where(kids >= 0, d, 10_000)
            nxt = safe[np.arange(n), np.argmin(d, axis=1)]
            node = np.where(inner, nxt, node)
        return self.word_of_node[node].astype(np.int64)

    def transform(self, desc: U8) -> BowVector:
        """The tf-idf bag-of-words vector of one image's descriptors (unit L1 norm)."""
        if len(desc) == 0:
            return BowVector(np.zeros(0, np.int64), np.zeros(0))
        w = self.words(desc)
        words, counts = np.unique(w, return_counts=True)
        weights = counts / len(w) * self.idf[words]
        keep = weights > 0
        words, weights = words[keep], weights[keep]
        total = weights.sum()
        return BowVector(words, weights / total if total > 0 else weights)

    # ---- storage
    def save(self, path: str | Path) -> None:
        """Write a compressed ``.npz`` with a JSON header (format, version, k, depth, training info)."""
        from fusionkit.io.atomic import atomic_open

        header = {"format": FORMAT, "version": VERSION, "k": self.k, "depth": self.depth,
                  "n_words": self.n_words, **self.info}
        with atomic_open(path, "wb") as f:
            np.savez_compressed(f, header=np.array(json.dumps(header)), centres=self.centres,  # type: ignore[arg-type]
                                children=self.children, word_of_node=self.word_of_node, idf=self.idf)

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(str(z["header"]))
                arrays = {k: z[k] for k in ("centres", "children", "word_of_node", "idf")}
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{path}: not an ORB vocabulary file ({exc})") from exc
        if header.get("format") != FORMAT:
            raise InputError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
        if header.get("version") != VERSION:
            raise InputError(f"{path}: vocabulary version {header.get('version')!r}, this code reads {VERSION}")
        info = {k: v for k, v in header.items() if k not in ("format", "version", "k", "depth", "n_words")}
        return cls(arrays["centres"], arrays["children"], arrays["word_of_node"], arrays["idf"],
                   int(header["k"]), int(header["depth"]), info)


_default: Vocabulary | None = None
_default_lock = threading.Lock()


def default_vocabulary() -> Vocabulary:
    """The vocabulary shipped with the package (loaded once)."""
    global _default
    with _default_lock:
        if _default is None:
            ref = resources.files("fusionkit.plugins.orb_tracker") / "data" / _DEFAULT_FILE
            with resources.as_file(ref) as p:
                _default = Vocabulary.load(p)
        return _default


# ---- training
def _majority(desc_bits: NDArray[np.uint8]) -> U8:
    """Bitwise majority of unpacked descriptors (M, 256) -> packed (32,)."""
    return np.packbits(desc_bits.mean(axis=0) >= 0.5)


def _kmajority(desc: U8, k: int, rng: np.random.Generator, iterations: int) -> tuple[U8, NDArray[np.int64]]:
    """Cluster descriptors into ``k`` groups (k-means++ seeding, Hamming distance, majority centres)."""
    n = len(desc)
    centres = [desc[rng.integers(n)]]
    dmin = hamming(desc, centres[0][None, :]).astype(np.float64)
    for _ in range(1, k):
        p = dmin**2
        if p.sum() <= 0:
            break
        c = desc[rng.choice(n, p=p / p.sum())]
        centres.append(c)
        dmin = np.minimum(dmin, hamming(desc, c[None, :]))
    C = np.stack(centres)
    bits = np.unpackbits(desc, axis=1)
    assign = np.zeros(n, dtype=np.int64)
    for it in range(iterations):
        d = hamming(desc[:, None, :], C[None, :, :])
        new = np.argmin(d, axis=1)
        if it > 0 and np.array_equal(new, assign):
            break
        assign = new
        C = np.stack([_majority(bits[assign == j]) if np.any(assign == j) else C[j] for j in range(len(C))])
    return C, assign


def train_vocabulary(images_desc: Iterable[U8], k: int = 10, depth: int = 4, *, seed: int = 0,
                     iterations: int = 10, info: dict[str, object] | None = None,
                     progress: Callable[[str], None] | None = None) -> Vocabulary:
    """Train a vocabulary on the descriptors of a set of images (one (N_i, 32) array per image)."""
    per_image = [np.ascontiguousarray(d, dtype=np.uint8) for d in images_desc if len(d)]
    if not per_image:
        raise ValueError("no descriptors to train a vocabulary on")
    desc = np.concatenate(per_image)
    rng = np.random.default_rng(seed)
    centres: list[U8] = [_majority(np.unpackbits(desc[: min(len(desc), 20000)], axis=1))]
    children: list[list[int]] = [[-1] * k]
    # breadth-first: (node, member indices, level)
    todo: list[tuple[int, NDArray[np.int64], int]] = [(0, np.arange(len(desc)), 0)]
    while todo:
        node, members, level = todo.pop(0)
        if level >= depth or len(members) <= k:
            continue
        C, assign = _kmajority(desc[members], k, rng, iterations)
        for j in range(len(C)):
            sub = members[assign == j]
            if len(sub) == 0:
                continue
            child = len(centres)
            centres.append(C[j])
            children.append([-1] * k)
            children[node][j] = child
            todo.append((child, sub, level + 1))
        if progress is not None and level < 2:
            progress(f"level {level}: node {node} split into {len(C)} ({len(members)} descriptors)")
    ch = np.array(children, dtype=np.int32)
    leaf = ~(ch >= 0).any(axis=1)
    word_of_node = np.full(len(ch), -1, dtype=np.int32)
    word_of_node[leaf] = np.arange(int(leaf.sum()), dtype=np.int32)
    voc = Vocabulary(np.stack(centres), ch, word_of_node, np.ones(int(leaf.sum())), k, depth, info)
    # idf over the training images
    n_img = np.zeros(voc.n_words)
    for d in per_image:
        n_img[np.unique(voc.words(d))] += 1
    voc.idf = np.log(len(per_image) / np.maximum(n_img, 1.0))
    return voc


# ---- the inverted index
class KeyframeDatabase:
    """Bag-of-words vectors of the map's keyframes and the inverted index word -> keyframe ids.

    Thread-safe: tracking queries it (relocalization) while the back end adds and removes keyframes.
    """

    def __init__(self, vocabulary: Vocabulary) -> None:
        self.voc = vocabulary
        self.lock = threading.Lock()
        self.vectors: dict[int, BowVector] = {}
        self._index: list[set[int]] = [set() for _ in range(vocabulary.n_words)]

    def __len__(self) -> int:
        return len(self.vectors)

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self.vectors

    def add(self, kf_id: int, vec: BowVector) -> None:
        with self.lock:
            self.vectors[kf_id] = vec
            for w in vec.words.tolist():
                self._index[w].add(kf_id)

    def erase(self, kf_id: int) -> None:
        with self.lock:
            vec = self.vectors.pop(kf_id, None)
            if vec is not None:
                for w in vec.words.tolist():
                    self._index[w].discard(kf_id)

    def clear(self) -> None:
        with self.lock:
            self.vectors.clear()
            self._index = [set() for _ in range(self.voc.n_words)]

    def query(self, vec: BowVector, *, exclude: set[int] | frozenset[int] = frozenset(),
              min_score: float = 0.0, neighbours: Callable[[int], list[int]] | None = None,
              max_results: int = 10, min_common_ratio: float = 0.8) -> list[tuple[int, float]]:
        """Keyframes that look like ``vec``, best first, as (keyframe id, accumulated score).

        Keyframes sharing at least ``min_common_ratio`` of the best count of shared words and scoring
        at least ``min_score`` are kept; with ``neighbours`` (a keyframe's covisible keyframe ids) each
        keeps the best keyframe of its group and the group's summed score, and groups scoring under
        0.75 of the best group are dropped (ORB-SLAM's candidate selection).
        """
        with self.lock:
            common: dict[int, int] = {}
            for w in vec.words.tolist():
                for kid in self._index[w]:
                    if kid not in exclude:
                        common[kid] = common.get(kid, 0) + 1
            if not common:
                return []
            most = max(common.values())
            cand = [kid for kid, c in common.items() if c >= min_common_ratio * most]
            scores = {kid: vec.score(self.vectors[kid]) for kid in cand}
        scores = {kid: s for kid, s in scores.items() if s >= min_score}
        if not scores:
            return []
        if neighbours is None:
            return sorted(scores.items(), key=lambda kv: -kv[1])[:max_results]
        groups: list[tuple[int, float]] = []
        for kid, s in scores.items():
            acc, best, best_s = s, kid, s
            for nid in neighbours(kid):
                ns = scores.get(nid)
                if ns is not None:
                    acc += ns
                    if ns > best_s:
                        best, best_s = nid, ns
            groups.append((best, acc))
        top = max(a for _, a in groups)
        out: dict[int, float] = {}
        for kid, acc in groups:
            if acc >= 0.75 * top and acc > out.get(kid, -1.0):
                out[kid] = acc
        return sorted(out.items(), key=lambda kv: -kv[1])[:max_results]
