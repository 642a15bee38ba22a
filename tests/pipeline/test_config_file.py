"""config_from_mapping / read_config_file: TOML tables onto nested frozen dataclasses."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from morphable.pipeline.config import ConfigError, config_from_mapping, read_config_file


@dataclass(frozen=True)
class Step:
    size: float = 1.0
    name: str = "step"

    def __post_init__(self) -> None:
        if self.size <= 0:
            raise ValueError(f"size must be positive, got {self.size}")


@dataclass(frozen=True)
class Stage:
    kind: Literal["fast", "slow"] = "fast"
    count: int = 3
    enabled: bool = True
    folder: Path | None = None
    limit: float | None = 2.5
    weights: tuple[float, ...] = (1.0, 2.0)
    step: Step = Step()
    extra: Step | None = None
    steps: tuple[Step, ...] = ()


def test_defaults_and_nested_tables(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(
        '[stage]\nkind = "slow"\ncount = 7\nfolder = "lm"\nlimit = 3\nweights = [1, 0.5]\n'
        "[stage.step]\nsize = 4\n"
        '[stage.extra]\nname = "more"\n'
        '[[stage.steps]]\nsize = 2.0\n[[stage.steps]]\nname = "b"\n'
    )
    tables = read_config_file(path, tables=("stage", "other"))
    stage = config_from_mapping(Stage, tables["stage"], source=str(path), table="stage")
    assert stage == Stage(
        kind="slow",
        count=7,
        folder=Path("lm"),
        limit=3.0,
        weights=(1.0, 0.5),
        step=Step(size=4.0),
        extra=Step(name="more"),
        steps=(Step(size=2.0), Step(name="b")),
    )
    assert isinstance(stage.limit, float) and isinstance(stage.step.size, float)
    assert config_from_mapping(Stage, {}, source="x") == Stage()


def test_an_optional_nested_config_is_switched_by_a_boolean():
    assert config_from_mapping(Stage, {"extra": True}, source="x").extra == Step()
    assert config_from_mapping(Stage, {"extra": False}, source="x").extra is None


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"cuont": 1}, r"run\.toml: \[stage\] unknown key 'cuont' \(known: kind, count,"),
        ({"step": {"sise": 1}}, r"run\.toml: \[stage\.step\] unknown key 'sise'"),
        ({"count": 2.5}, r"\[stage\] count must be int, got 2\.5"),
        ({"count": True}, r"count must be int, got True"),
        ({"enabled": 1}, r"enabled must be bool"),
        ({"kind": "medium"}, r"kind must be one of 'fast', 'slow', got 'medium'"),
        ({"weights": [1, "a"]}, r"weights must be float, got 'a'"),
        ({"step": 3}, r"step must be Step, got 3"),
        ({"step": {"size": -1}}, r"run\.toml: \[stage\.step\] size must be positive, got -1\.0"),
        ({"folder": 5}, r"folder must be"),
    ],
)
def test_errors_name_the_file_the_table_and_the_key(mapping, message):
    with pytest.raises(ConfigError, match=message):
        config_from_mapping(Stage, mapping, source="run.toml", table="stage")


def test_the_file_reader_refuses_other_tables_and_bad_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[stage]\ncount = 1\n[stgae]\ncount = 2\n")
    with pytest.raises(ConfigError, match=r"c\.toml: unknown table \[stgae\]"):
        read_config_file(path, tables=("stage",))
    path.write_text("stage = 3\n")
    with pytest.raises(ConfigError, match="must be a table"):
        read_config_file(path, tables=("stage",))
    path.write_text("[stage\n")
    with pytest.raises(ConfigError, match=r"c\.toml: not valid TOML"):
        read_config_file(path, tables=("stage",))
    with pytest.raises(ConfigError, match="not found"):
        read_config_file(tmp_path / "none.toml", tables=("stage",))


def test_stage_configs_load_from_a_file(tmp_path):
    """The project's own stage configs: [correspond] with its landmark prior, [build]."""
    from morphable.correspond.config import CorrespondConfig
    from morphable.correspond.landmark_prior import LandmarkPriorConfig
    from morphable.model.build import BuildConfig

    path = tmp_path / "morphable.toml"
    path.write_text(
        '[correspond]\nwarp = "pwa"\nrefine = "nicp"\nlandmarks_dir = "lm"\n'
        "[correspond.landmark_prior]\nshared_weight = 0.3\n"
        '[build]\ngroup_by = "subject"\nn_components = 4\noutlier_fraction = 0.1\n'
    )
    tables = read_config_file(path, tables=("correspond", "build"))
    correspond = config_from_mapping(
        CorrespondConfig, tables["correspond"], source=str(path), table="correspond"
    )
    assert correspond.warp == "pwa" and correspond.landmarks_dir == Path("lm")
    assert correspond.landmark_prior == LandmarkPriorConfig(shared_weight=0.3)
    build = config_from_mapping(BuildConfig, tables["build"], source=str(path), table="build")
    assert build == BuildConfig(group_by="subject", n_components=4, outlier_fraction=0.1)
    with pytest.raises(ConfigError, match=r"\[build\] outlier_fraction must lie in \[0, 1\)"):
        config_from_mapping(BuildConfig, {"outlier_fraction": 1.0}, source="f", table="build")


def test_nicp_and_flow_configs_load_as_tables(tmp_path):
    """The tables [correspond.nicp] and [correspond.flow] (with [[correspond.flow.features]])
    fill NICPConfig and FlowConfig: what CorrespondConfig's nicp and flow fields take."""
    from morphable.correspond.nicp import NICPConfig
    from morphable.correspond.texture_flow import FlowConfig, FlowFeature

    path = tmp_path / "tuned.toml"
    path.write_text(
        "[correspond.nicp]\nstiffness = [20, 5, 1]\nlandmark_weight = [10.0, 10.0, 10.0]\n"
        "max_inner = 2\n"
        "[correspond.flow]\npixel_mm = 0.8\n"
        '[[correspond.flow.features]]\nsignal = "luminance"\nfine_mm = 0.5\ncoarse_mm = 2.0\n'
        "attachment = 8\n"
    )
    tables = read_config_file(path, tables=("correspond",))["correspond"]
    nicp = config_from_mapping(
        NICPConfig, tables["nicp"], source=str(path), table="correspond.nicp"
    )
    assert nicp == NICPConfig(stiffness=(20.0, 5.0, 1.0), landmark_weight=(10.0,) * 3, max_inner=2)
    flow = config_from_mapping(
        FlowConfig, tables["flow"], source=str(path), table="correspond.flow"
    )
    assert flow.pixel_mm == 0.8
    assert flow.features == (FlowFeature("luminance", 0.5, 2.0, 8.0),)
    with pytest.raises(ConfigError, match=r"\[correspond\.nicp\] unknown key 'stifness'"):
        config_from_mapping(NICPConfig, {"stifness": [1]}, source="f", table="correspond.nicp")


def test_the_correspond_table_reaches_the_algorithm_configs_it_composes(tmp_path):
    """[correspond.nicp] and [correspond.flow] land in CorrespondConfig.nicp / .flow, the
    configs the refinement steps run with; the untouched fields keep their defaults."""
    from morphable.correspond.config import CorrespondConfig
    from morphable.correspond.nicp import NICPConfig
    from morphable.correspond.texture_flow import FlowConfig
    from morphable.pipeline.config import config_from_mapping, read_config_file

    path = tmp_path / "stage.toml"
    path.write_text(
        '[correspond]\nrefine = "nicp"\ncontour = "fixed"\n'
        "[correspond.nicp]\ngamma = 2.0\n[correspond.flow]\npixel_mm = 0.8\n"
    )
    tables = read_config_file(path, tables=("correspond", "build"))
    config = config_from_mapping(
        CorrespondConfig, tables["correspond"], source=str(path), table="correspond"
    )
    assert config.refine == "nicp" and config.contour == "fixed"
    assert config.nicp == NICPConfig(gamma=2.0)
    assert config.flow == FlowConfig(pixel_mm=0.8)
