"""The bag-of-binary-words vocabulary and the keyframe database (vocabulary.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionkit.errors import InputError
from fusionkit.plugins.orb_tracker.features import OrbExtractor
from fusionkit.plugins.orb_tracker.vocabulary import KeyframeDatabase, Vocabulary, default_vocabulary, train_vocabulary
from fusionkit.sim import simulate


def _clustered(rng: np.random.Generator, n_clusters: int, per: int, flips: int) -> tuple[np.ndarray, np.ndarray]:
    centres = rng.integers(0, 256, (n_clusters, 32), dtype=np.uint8)
    label = np.repeat(np.arange(n_clusters), per)
    d = centres[label].copy()
    bits = np.unpackbits(d, axis=1)
    for r in range(len(d)):
        bits[r, rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1), label


def test_training_separates_clusters_and_idf_weighs_rare_words(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    desc, label = _clustered(rng, 9, 64, 12)
    # 8 'images': image i holds cluster i + 1 and an eighth of cluster 0 (in every image: idf 0)
    zero = np.flatnonzero(label == 0)
    images = [np.concatenate([desc[label == i + 1], desc[zero[8 * i: 8 * i + 8]]]) for i in range(8)]
    voc = train_vocabulary(images, k=9, depth=1, seed=1)
    words = voc.words(desc)
    # every cluster falls in one word, and different clusters in different words
    assert all(len(set(words[label == c].tolist())) == 1 for c in range(9))
    assert len(set(words.tolist())) == 9
    assert voc.idf[words[label == 0][0]] == pytest.approx(0.0)
    assert voc.idf[words[label == 3][0]] == pytest.approx(np.log(8 / 1))
    # L1 score: 1 with itself, 0 with an image sharing only the word every image has
    a, b = voc.transform(images[3]), voc.transform(images[5])
    assert a.weights.sum() == pytest.approx(1.0)
    assert a.score(a) == pytest.approx(1.0)
    assert a.score(b) == pytest.approx(0.0)
    voc.save(tmp_path / "v.npz")
    back = Vocabulary.load(tmp_path / "v.npz")
    assert np.array_equal(back.words(desc), words) and back.n_words == voc.n_words


def test_shipped_vocabulary_is_small_and_says_what_it_was_trained_on() -> None:
    voc = default_vocabulary()
    assert 2000 <= voc.n_words <= 20000
    trained = json.dumps(voc.info.get("trained_on"))
    assert "sim room seed 11" in trained and "kitti" not in trained.lower()
    path = Path(__file__).parents[3] / "fusionkit/plugins/orb_tracker/data/orb_vocabulary.npz"
    assert path.stat().st_size < 5e6


def test_bad_vocabulary_file(tmp_path: Path) -> None:
    (tmp_path / "x.npz").write_text("nope")
    with pytest.raises(InputError, match="not an ORB vocabulary file"):
        Vocabulary.load(tmp_path / "x.npz")


def test_database_finds_the_same_place_on_the_second_lap() -> None:
    """Simulated square walk (room seed 0, not in the training set): frames of the second lap retrieve
    the first-lap frame taken at the same place, among frames all round the room."""
    rec = simulate("room", "square_cw", seconds=40.0, seed=0, still_s=3.0, **{"lidar.enabled": False})
    ext = OrbExtractor(1000)
    voc = default_vocabulary()
    db = KeyframeDatabase(voc)
    first_lap = list(range(80, 400, 40))  # 8 frames round the first lap
    for i in first_lap:
        db.add(i, voc.transform(ext.extract(rec.image(i)).desc))
    pos = {i: rec.T_world_cam(int(rec.camera_t_ns[i]))[:3, 3] for i in first_lap}
    hits = 0
    queries = [560, 640]  # second lap (the first ends at frame 406)
    for q in queries:
        p = rec.T_world_cam(int(rec.camera_t_ns[q]))[:3, 3]
        nearest = min(first_lap, key=lambda i: float(np.linalg.norm(pos[i] - p)))
        best = db.query(voc.transform(ext.extract(rec.image(q)).desc), max_results=1)
        hits += bool(best) and abs(best[0][0] - nearest) <= 40
    assert hits == len(queries)
    db.erase(first_lap[0])
    assert first_lap[0] not in db and len(db) == len(first_lap) - 1
