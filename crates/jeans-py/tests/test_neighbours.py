"""jeans.neighbours against brute force in numpy (same distance arithmetic, so exact)."""

import numpy as np
import pytest

import jeans


def separations(pos, box):
    """d[a, b] = pos[a] - pos[b], minimum image as the library takes it."""
    d = pos[:, None, :] - pos[None, :, :]
    if box is not None:
        L = np.broadcast_to(np.asarray(box, float), (3,))
        d = np.where(d > 0.5 * L, d - L, np.where(d < -0.5 * L, d + L, d))
    return d


def brute_d2(pos, box=None):
    d = separations(pos, box)
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
    np.fill_diagonal(d2, np.inf)
    return d2


def brute_knn(pos, k, box=None):
    d2 = brute_d2(pos, box)
    n = len(pos)
    idx = np.empty((n, k), np.int64)
    for a in range(n):
        order = np.lexsort((np.arange(n), d2[a]))  # by distance, ties by index
        idx[a] = order[:k]
    return np.sqrt(np.take_along_axis(d2, idx, axis=1)), idx


CASES = {
    "open": (lambda rng: rng.normal(size=(700, 3)), None),
    "periodic": (lambda rng: rng.random((700, 3)) * [1.0, 2.0, 1.5], (1.0, 2.0, 1.5)),
    # A lattice: many exactly equal distances, so the tie rule decides.
    "lattice": (lambda rng: np.stack(np.meshgrid(*[np.arange(8.0)] * 3, indexing="ij"), -1)
                .reshape(-1, 3), 8.0),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("k", [1, 7, 32])
def test_k_nearest(case, k):
    make, box = CASES[case]
    pos = make(np.random.default_rng(1))
    dist, idx = jeans.neighbours(pos, k=k, box=box)
    ref_dist, ref_idx = brute_knn(pos, k, box)
    assert dist.shape == idx.shape == (len(pos), k) and idx.dtype == np.int64
    assert np.array_equal(idx, ref_idx) and np.array_equal(dist, ref_dist)


@pytest.mark.parametrize("case", sorted(CASES))
def test_within_radius(case):
    make, box = CASES[case]
    pos = make(np.random.default_rng(2))
    radius = 1.5 if case == "lattice" else 0.3
    indptr, indices, dist = jeans.neighbours(pos, radius=radius, box=box)
    d2 = brute_d2(pos, box)
    assert indptr.shape == (len(pos) + 1,) and indptr[0] == 0 and indptr[-1] == len(indices)
    for a in range(len(pos)):
        ref = np.nonzero(d2[a] < radius * radius)[0]
        row = slice(indptr[a], indptr[a + 1])
        assert np.array_equal(indices[row], ref)
        assert np.array_equal(dist[row], np.sqrt(d2[a, ref]))
    if case == "lattice":  # 6 faces, 12 edges at sqrt 2: 18 within 1.5
        assert np.all(np.diff(indptr) == 18)


def test_same_answer_for_any_thread_count():
    pos = np.random.default_rng(3).random((30000, 3))
    one = jeans.neighbours(pos, k=16, box=1.0, threads=1)
    two = jeans.neighbours(pos, k=16, box=1.0, threads=2)
    assert all(np.array_equal(a, b) for a, b in zip(one, two))
    one = jeans.neighbours(pos, radius=0.03, threads=1)
    two = jeans.neighbours(pos, radius=0.03, threads=2)
    assert all(np.array_equal(a, b) for a, b in zip(one, two))


@pytest.mark.parametrize("kwargs, exc, fragment", [
    ({}, ValueError, "give exactly one of k and radius"),
    ({"k": 3, "radius": 0.1}, ValueError, "give exactly one of k and radius"),
    ({"k": 0}, ValueError, "k = 0 must be in 1..20"),
    ({"k": 20}, ValueError, "k = 20 must be in 1..20"),
    ({"k": 2.5}, TypeError, "k = 2.5: expected an integer"),
    ({"radius": -1.0}, ValueError, "radius = -1 must be finite and > 0"),
    ({"radius": 0.6, "box": 1.0}, ValueError, "radius = 0.6 must be below half the smallest box side (0.5)"),
])
def test_bad_arguments(kwargs, exc, fragment):
    pos = np.random.default_rng(4).random((20, 3))
    with pytest.raises(exc) as e:
        jeans.neighbours(pos, **kwargs)
    assert fragment in str(e.value)
