"""Model-based landmark refinement (issue 18): a grossly wrong landmark is replaced by the
prediction of a model of the other subjects fitted to its scan; hand corrections and 3D
files are not touched; a build can iterate it."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from morphable.correspond.config import CorrespondConfig
from morphable.dataset import find_scans
from morphable.errors import MorphableError
from morphable.geometry import Landmarks
from morphable.io.landmarks import read_mesh_csv, write_landmarks
from morphable.model.build import BuildConfig
from morphable.pipeline.build import build_dataset
from morphable.pipeline.correspond import correspond_dataset
from morphable.pipeline.refine_landmarks import REPORT, refine_dataset_landmarks, refined_config
from morphable.synth import synthesise_dataset

FAST = {"grid_step": 3.0, "texture_width": 64}
#: the corrupted landmark (iBUG 19, the middle of the right brow) is clicked on the left brow
WRONG, AT = 19, 24


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    data = tmp_path_factory.mktemp("refine") / "scans"
    synthesise_dataset(data, subjects=3, emotions=("neutral", "happy"), seed=3, workers=1)
    return data, find_scans(data)


def annotate(dataset, folder: Path, wrong: str) -> None:
    """True texture landmarks; on ``wrong``, a brow point clicked on the other brow (~45 mm off)."""
    for scan in dataset:
        with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as truth:
            pixels = np.array(truth["landmarks_2d"])
        if scan.id == wrong:
            pixels[WRONG] = pixels[AT]
        target = folder / f"{scan.id}.pts"
        target.parent.mkdir(parents=True, exist_ok=True)
        write_landmarks(target, Landmarks(pixels))


def truth_3d(scan) -> np.ndarray:
    with np.load(scan.path.with_name(scan.path.stem + ".gt.npz")) as truth:
        return np.array(truth["landmarks_3d"])


@pytest.fixture(scope="module")
def first(scans, tmp_path_factory):
    """The scans annotated, one with a wrong jaw point, and their first correspondence."""
    data, dataset = scans
    root = tmp_path_factory.mktemp("first")
    wrong = dataset.scans[2]
    annotate(dataset, root / "lm", wrong.id)
    config = CorrespondConfig(landmarks_dir=root / "lm", **FAST)
    correspond_dataset(dataset, root / "corr", config)
    return root, config, wrong


def test_a_grossly_wrong_landmark_is_replaced_by_the_model_prediction(scans, first, tmp_path):
    data, dataset = scans
    root, config, wrong = first
    refined = refine_dataset_landmarks(dataset, root / "corr", tmp_path / "lm", config)
    assert WRONG in refined.replaced[wrong.id]
    stage = read_mesh_csv(tmp_path / "lm" / f"{wrong.id}.mesh.csv")
    assert stage.source[WRONG] == "model" and stage.status[WRONG] == "ok"
    truth = truth_3d(wrong)
    clicked = np.linalg.norm(truth[AT] - truth[WRONG])
    after = np.linalg.norm(stage.landmarks.points[WRONG] - truth[WRONG])
    assert clicked > 20.0 and after < clicked / 2  # mm
    # the report lists every landmark of every scan, the replaced one with its distance
    rows = list(csv.DictReader((tmp_path / "lm" / REPORT).open()))
    assert len(rows) == 68 * len(dataset)
    mine = [r for r in rows if r["scan"] == wrong.id and int(r["landmark"]) == WRONG]
    assert mine[0]["replaced"] == "1" and float(mine[0]["distance_mm"]) > 10.0
    # the second correspondence reads the refined files, with their sources
    again = correspond_dataset(dataset, tmp_path / "corr", refined_config(config, refined))
    assert len(again.registered) == len(dataset)
    meta = json.loads((tmp_path / "corr" / "registered" / f"{wrong.id}.json").read_text())
    assert meta["landmarks"]["sources"].get("model", 0) >= 1


def test_hand_corrections_are_never_replaced(scans, first, tmp_path):
    data, dataset = scans
    root, config, wrong = first
    marker = root / "lm" / f"{wrong.id}.pts.manual"
    marker.touch()
    try:
        refined = refine_dataset_landmarks(dataset, root / "corr", tmp_path / "lm", config)
    finally:
        marker.unlink()
    assert refined.replaced[wrong.id] == ()
    stage = read_mesh_csv(tmp_path / "lm" / f"{wrong.id}.mesh.csv")
    assert set(stage.source) == {"manual"}


def test_3d_landmark_files_are_not_refined(scans, first, tmp_path):
    data, dataset = scans
    root, _, _ = first
    with pytest.raises(MorphableError, match="taken as given"):
        refine_dataset_landmarks(
            dataset, root / "corr", tmp_path, CorrespondConfig(landmark_suffix=".csv")
        )


def test_build_iterates_refinement_and_registers_from_the_refined_landmarks(scans, first, tmp_path):
    data, dataset = scans
    root, config, wrong = first
    build_dataset(
        data,
        tmp_path / "build",
        BuildConfig(evaluate=False),
        correspond_config=config,
        refine_landmarks=1,
    )
    assert (tmp_path / "build" / "refine" / "landmarks" / REPORT).is_file()
    meta = json.loads(
        (tmp_path / "build" / "correspond" / "registered" / f"{wrong.id}.json").read_text()
    )
    assert meta["landmarks"]["file"].startswith(str(tmp_path / "build" / "refine" / "landmarks"))
    assert (tmp_path / "build" / "model.h5").is_file()
