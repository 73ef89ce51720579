"""The cage slice's compiled kernels give scipy's / numpy's arrays bit for bit (planner._slice_kernel,
planner._grid_kernel)."""
import numpy as np
import pytest
from scipy import ndimage

from planner._grid_kernel import free_cells
from planner._slice_kernel import component_picks, label6, relabel_count, taxicab_distance
from planner.cage_slice import _periodic_roots

SHAPES = [(30, 20, 17), (1, 5, 3), (40, 1, 1), (7, 9, 24)]


def _merge_periodic(labels: np.ndarray, n: int) -> np.ndarray:
    """ndimage.label's labels joined across the theta seam (the reference the kernels are held to)."""
    return _periodic_roots((labels[..., 0], labels[..., -1]), n)[labels]


def _arrays():
    rng = np.random.default_rng(3)
    for shape in SHAPES:
        for p in (0.0, 0.2, 0.5, 0.75, 0.95, 1.0):
            yield rng.random(shape) < p


@pytest.mark.parametrize("free", list(_arrays()))
def test_labelling_matches_scipy(free):
    ref, n_ref = ndimage.label(free)
    lab, final, n = label6(free)
    assert n == n_ref
    assert np.array_equal(final[lab], ref)
    merged = _merge_periodic(ref, n_ref)
    counts = relabel_count(lab, _periodic_roots((ref[..., 0], ref[..., -1]), n)[final].astype(np.int32))
    assert np.array_equal(lab, merged)
    assert np.array_equal(counts, np.bincount(merged.ravel(), minlength=len(counts)))


@pytest.mark.parametrize("free", list(_arrays()))
def test_taxicab_distance_matches_scipy(free):
    assert np.array_equal(taxicab_distance(free), ndimage.distance_transform_cdt(free, metric="taxicab"))


@pytest.mark.parametrize("free", list(_arrays()))
def test_component_picks_match_value_indices(free):
    labels = _merge_periodic(*ndimage.label(free))
    dist = ndimage.distance_transform_cdt(free, metric="taxicab")
    comps = [int(c) for c in np.unique(labels[labels > 0])]
    slot = np.full(labels.max() + 1, -1, np.int64)
    ranks = np.full((len(comps), 2), -1, np.int64)
    members = ndimage.value_indices(labels, ignore_value=0)
    for s, lab in enumerate(comps):
        slot[lab] = s
        perm = np.random.default_rng(lab).permutation(len(members[lab][0]))[:2]
        ranks[s, :len(perm)] = perm
    deepest, picks = component_picks(labels.astype(np.int32), dist, slot, ranks)
    for s, lab in enumerate(comps):
        idx = members[lab]
        pos = [int(i[int(np.argmax(dist[idx]))]) for i in idx]
        assert np.unravel_index(int(deepest[s]), labels.shape) == tuple(pos)
        cells = np.stack(idx, axis=1)
        want = cells[np.random.default_rng(lab).permutation(len(cells))[:2]]
        got = [np.unravel_index(int(f), labels.shape) for f in picks[s] if f >= 0]
        assert np.array_equal(np.array(got).reshape(-1, 3), want)


def test_free_cells_matches_the_numpy_gather():
    rng = np.random.default_rng(5)
    img = (rng.random((50, 70)) < 0.4).astype(np.uint8)
    col = rng.integers(0, 70, size=(11, 13, 3))
    row = rng.integers(0, 50, size=(9, 13, 3))
    ref = np.ones((11, 9, 13), bool)
    for k in range(3):
        ref &= img[row[None, :, :, k], col[:, None, :, k]] == 0
    assert np.array_equal(free_cells(np.ascontiguousarray(img.T), col, row), ref)
