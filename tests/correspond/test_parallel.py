"""Per-scan correspondence stages on a local Dask cluster: the same bytes as in-process."""

from __future__ import annotations

from pathlib import Path

import pytest

from morphable.dataset import find_scans
from morphable.pipeline import map_items
from morphable.pipeline.correspond import CorrespondConfig, correspond_dataset

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    """2 subjects x 2 emotions (procedural prior) with 3D truth landmarks, and one bad scan."""
    from morphable.synth import synthesise_dataset, write_truth_landmarks
    from morphable.synth.scanner import ScannerConfig

    root = tmp_path_factory.mktemp("parallel")
    small = ScannerConfig(width=240, height=300, focal=490.0)
    synthesise_dataset(
        root / "scans",
        subjects=2,
        emotions=("neutral", "happy"),
        seed=3,
        workers=1,
        scanner=small,
    )
    (root / "scans" / "manifest.csv").unlink()
    write_truth_landmarks(find_scans(root / "scans"), root / "lm")
    bad = root / "scans" / "M009" / "Sad" / "000.obj"
    bad.parent.mkdir(parents=True)
    bad.write_text("v 0 0 0\nf 1 2 3\n")
    config = CorrespondConfig(
        landmarks_dir=root / "lm", landmark_suffix=".csv", grid_step=4.0, texture_width=64
    )
    return find_scans(root / "scans"), config


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_one_and_two_workers_write_identical_bytes(small_dataset, tmp_path):
    dataset, config = small_dataset
    serial = correspond_dataset(dataset, tmp_path / "w1", config, workers=1)
    stages = []
    parallel = correspond_dataset(
        dataset,
        tmp_path / "w2",
        config,
        workers=2,
        progress=lambda stage, done, total: stages.append((stage, done, total)),
    )
    assert sorted(serial.registered) == sorted(parallel.registered) and len(serial.registered) == 4
    assert serial.failed == parallel.failed and list(serial.failed) == ["M009/Sad/000"]
    one, two = _files(tmp_path / "w1"), _files(tmp_path / "w2")
    assert sorted(one) == sorted(two)
    assert any(name.endswith(".ply") and name.startswith("registered") for name in one)
    for name in one:
        assert one[name] == two[name], name
    assert ("landmarks", 5, 5) in stages and ("registration", 4, 4) in stages


def _fail_on_odd(x: int, *, scale: int) -> int:
    if x % 2:
        raise ValueError(f"item {x} is odd")
    return x * scale


def test_map_items_keeps_order_and_records_failures_on_dask():
    items = list(range(7))
    local = map_items(_fail_on_odd, items, shared={"scale": 3})
    dask = map_items(_fail_on_odd, items, shared={"scale": 3}, workers=2)
    assert local == dask
    assert [o.value for o in dask if o.ok] == [0, 6, 12, 18]
    assert dask[3].error == "item 3 is odd"


def test_no_items_start_no_cluster():
    # Dask cannot scatter an empty list; a stage with nothing to do (the landmark prior
    # on a dataset too small for it) must still pass
    assert map_items(_fail_on_odd, [], shared={"scale": 1}, workers=2) == []
    assert map_items(_fail_on_odd, [], scheduler="tcp://127.0.0.1:1") == []


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers"):
        map_items(_fail_on_odd, [1], shared={"scale": 1}, workers=0)


def test_cache_skips_finished_registrations_with_identical_outputs(
    small_dataset, tmp_path, monkeypatch
):
    import morphable.pipeline.correspond as run

    dataset, config = small_dataset
    cache = tmp_path / "cache"
    correspond_dataset(dataset, tmp_path / "plain", config)
    correspond_dataset(dataset, tmp_path / "first", config, cache=cache)
    entries = sorted(cache.rglob("*.npz"))
    assert len(entries) == 4
    # a run killed mid-write leaves a torn entry at worst: it is recomputed, not trusted
    entries[0].write_bytes(entries[0].read_bytes()[:100])
    calls = []
    real = run.register_scan

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(run, "register_scan", counting)
    correspond_dataset(dataset, tmp_path / "again", config, cache=cache)
    assert len(calls) == 1  # only the torn entry was registered again
    plain, first, again = (_files(tmp_path / n) for n in ("plain", "first", "again"))
    assert plain == first == again
    # a changed stage parameter changes every key
    from dataclasses import replace

    correspond_dataset(dataset, tmp_path / "wider", replace(config, texture_width=48), cache=cache)
    assert len(calls) == 5 and len(list(cache.rglob("*.npz"))) == 8


def test_nicp_refinement_on_two_workers_and_from_cache_writes_identical_bytes(
    small_dataset, tmp_path, monkeypatch
):
    from dataclasses import replace

    import morphable.pipeline.steps as steps

    dataset, config = small_dataset
    config = replace(config, refine="nicp")
    correspond_dataset(dataset, tmp_path / "w1", config)
    stages = []
    correspond_dataset(
        dataset,
        tmp_path / "w2",
        config,
        workers=2,
        cache=tmp_path / "cache",
        progress=lambda stage, done, total: stages.append(stage),
    )
    assert stages.count("refinement") == 4
    assert len(list((tmp_path / "cache").rglob("*.npz"))) == 8  # 4 registrations, 4 refined

    def refuse(*args, **kwargs):
        raise AssertionError("refinement should come from the cache")

    monkeypatch.setattr(steps, "refine_registration", refuse)
    correspond_dataset(dataset, tmp_path / "w3", config, cache=tmp_path / "cache")
    one, two, three = (_files(tmp_path / n) for n in ("w1", "w2", "w3"))
    assert sorted(one) == sorted(two) == sorted(three)
    for name in one:
        assert one[name] == two[name] == three[name], name


def test_map_items_on_a_running_scheduler():
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0"
    ) as cluster:
        outcomes = map_items(
            _fail_on_odd, [2, 3, 4], shared={"scale": 2}, scheduler=cluster.scheduler_address
        )
    assert [o.value for o in outcomes] == [4, None, 8]
    assert outcomes[1].error == "item 3 is odd"
