"""Streaming correspondence: results handed over as they finish, sums in scan order, spills."""

from __future__ import annotations

import numpy as np
import pytest

from morphable.correspond.dense import Registration
from morphable.pipeline import iter_items
from morphable.pipeline.spill import SPILL_PREFIX, OrderedSums, RegistrationSpill
from morphable.transforms.similarity import Similarity


def _square(x: int) -> int:
    if x == 3:
        raise ValueError("three")
    return x * x


def test_iter_items_yields_every_index_once_in_process_and_on_dask():
    local = list(iter_items(_square, list(range(6))))
    assert [i for i, _ in local] == list(range(6))  # in-process: in order
    assert local[3][1].error == "three"
    pytest.importorskip("distributed")
    dask = sorted(iter_items(_square, list(range(6)), workers=2), key=lambda pair: pair[0])
    assert dask == local


def _registrations(rng, k=7, n=50):
    out = []
    for _ in range(k):
        q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        rotation = q * np.sign(np.linalg.det(q))
        transform = Similarity(rotation=rotation, scale=1.1, translation=np.array([1.0, 2, 3]))
        out.append(
            Registration(
                points=rng.normal(size=(n, 3)) * 40,
                colours=rng.random((n, 3)),
                texture=rng.integers(0, 255, (4, 5, 3), dtype=np.uint8),
                covered=rng.random(n) > 0.3,
                texture_coverage=0.5,
                to_aligned=transform,
            )
        )
    return out


def test_ordered_sums_equal_list_sums_bit_for_bit_whatever_the_arrival_order(rng):
    regs = _registrations(rng)
    aligned = [r.to_aligned.apply(r.points) for r in regs]
    covered = [r.covered for r in regs]
    total = np.zeros((50, 3))
    count = np.zeros(50)
    for a, c in zip(aligned, covered, strict=True):
        total[c] += a[c]
        count += c
    for arrival in (range(7), [3, 0, 6, 1, 2, 5, 4], range(6, -1, -1)):
        sums = OrderedSums(50)
        for i in arrival:
            sums.add(i, None if i == 2 else regs[i])  # scan 2 failed
        kept = [a for i, a in enumerate(aligned) if i != 2]
        assert np.array_equal(sums.mean(), np.mean(kept, axis=0))
        t, c = np.zeros((50, 3)), np.zeros(50)
        for i in range(7):
            if i != 2:
                t[covered[i]] += aligned[i][covered[i]]
                c += covered[i]
        assert np.array_equal(sums.total, t) and np.array_equal(sums.count, c)
        assert not sums.waiting


def test_spill_round_trip_keeps_every_array(rng, tmp_path):
    reg = _registrations(rng, k=1)[0]
    spill = RegistrationSpill(tmp_path)
    spill.save("F001/Happy/000", reg)
    back = spill.load("F001/Happy/000", reg.to_aligned)
    for name in ("points", "colours", "texture", "covered"):
        a, b = getattr(reg, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert back.texture_coverage == reg.texture_coverage


def test_correspond_leaves_no_spill_and_clears_a_stale_one(tmp_path):
    from morphable.dataset import find_scans
    from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset
    from morphable.synth import synthesise_dataset, write_truth_landmarks
    from morphable.synth.scanner import ScannerConfig

    small = ScannerConfig(width=240, height=300, focal=490.0)
    synthesise_dataset(tmp_path / "scans", subjects=1, seed=2, workers=1, scanner=small)
    dataset = find_scans(tmp_path / "scans")
    write_truth_landmarks(dataset, tmp_path / "lm")
    out = tmp_path / "out"
    stale = out / f"{SPILL_PREFIX}killed"
    stale.mkdir(parents=True)
    (stale / "x.npz").write_bytes(b"torn")
    config = CorrespondConfig(
        landmarks_dir=tmp_path / "lm", landmark_suffix=".csv", grid_step=4.0, texture_width=64
    )
    result = correspond_dataset(dataset, out, config)
    assert len(result.registered) == 3
    assert not list(out.glob(f"{SPILL_PREFIX}*"))
