"""Per-class settings keyed by class name in YAML: read in class_names order, unknown / missing names are
errors, class-index lists may name classes; the task description is derived, not kept twice."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from fsd.config import ConfigError, load_config
from fsd.engine.config import RunConfig, load_run_config
from fsd.models.config import FSDConfig, small_config
from fsd.structures.task import Task


def test_mapping_by_class_name_follows_class_names_order() -> None:
    topk = "model.grouping.warmup_topk={Cyclist: 5, Vehicle: 1, Pedestrian: 2}"
    assert load_run_config("small", [topk]).model.grouping.warmup_topk == (1, 2, 5)
    # reordering the classes reorders the values with them: the setting keeps its meaning
    cfg = load_run_config("small", ["model.class_names=[Cyclist, Vehicle, Pedestrian]", topk])
    assert cfg.model.grouping.warmup_topk == (5, 1, 2)
    assert dict(zip(cfg.model.class_names, cfg.model.grouping.warmup_topk)) == {
        "Vehicle": 1,
        "Pedestrian": 2,
        "Cyclist": 5,
    }


def test_class_index_lists_may_name_classes() -> None:
    cfg = load_run_config(
        "small", ["model.gc.refine_classes=[Cyclist]", "model.gc.corner_classes=[Vehicle, 2]"]
    )
    assert cfg.model.gc.refine_classes == (2,) and cfg.model.gc.corner_classes == (0, 2)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "model.grouping.connect_dists={Car: 0.6, Pedestrian: 0.1, Cyclist: 0.4}",
            r"unknown class name\(s\) \['Car'\]",
        ),
        (
            "model.grouping.connect_dists={Vehicle: 0.6, Pedestrian: 0.1}",
            r"no value for class\(es\) \['Cyclist'\]",
        ),
        ("model.gc.refine_classes=[Truck]", "'Truck' is not a class name"),
    ],
)
def test_unknown_or_missing_class_names_are_errors_naming_the_field(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as err:
        load_run_config("small", [override])
    assert str(err.value).startswith("model.")


def test_a_mapping_outside_any_class_list_is_an_error(tmp_path: Path) -> None:
    from fsd.models.config import GroupingConfig

    path = tmp_path / "g.yaml"
    path.write_text("warmup_topk: {Vehicle: 1}\n")
    with pytest.raises(ConfigError, match="needs class_names"):
        load_config(GroupingConfig, path)


def test_packaged_small_yaml_uses_names_and_equals_the_preset() -> None:
    text = (Path(__file__).resolve().parents[1] / "src/fsd/configs/small.yaml").read_text()
    assert "warmup_topk: {Vehicle: 300" in text and "refine_classes: [Vehicle, Cyclist]" in text
    assert load_run_config("small").model == small_config()


def test_task_is_derived_from_the_model_section() -> None:
    cfg = load_run_config("small")
    assert cfg.task == Task(cfg.model.class_names, cfg.model.point_channels, cfg.model.point_range)
    assert cfg.task == cfg.model.task and cfg.crop_range == cfg.model.point_range  # small: one range
    waymo = load_run_config("waymo")
    assert waymo.crop_range == (-74.88, -74.88, -2.0, 74.88, 74.88, 4.0) != waymo.task.point_range
    dense = load_run_config("dense_small")
    assert dense.task.point_range == dense.dense.point_range
    assert load_config(RunConfig, None, ["data.point_range=[-9, -9, -2, 9, 9, 4]"]).crop_range[0] == -9
    with pytest.raises(ValueError, match="start with x, y, z"):
        Task(("A",), ("intensity",), (0, 0, 0, 1, 1, 1))
    assert FSDConfig().task.class_names == ("Vehicle", "Pedestrian", "Cyclist")


def test_an_override_inside_a_section_keeps_the_sections_other_defaults() -> None:
    # gc.sir defaults to SIR2's six blocks (GroupCorrectionConfig's default factory), not SIRConfig()'s three:
    # setting its width alone must not reset its depth.
    from fsd.models.config import GroupCorrectionConfig

    base = GroupCorrectionConfig().sir
    cfg = load_config(RunConfig, "waymo", ["model.gc.sir.hidden=32"])
    assert cfg.model.gc.sir.hidden == 32
    assert cfg.model.gc.sir.num_blocks == base.num_blocks == 6
    assert dataclasses.replace(cfg.model.gc.sir, hidden=base.hidden) == base


# Every packaged FSD preset writes each per-class field by class name, so that reordering class_names moves
# each value with its class (lists by position would silently change their meaning).
_PER_CLASS = {
    "grouping": ("score_thresholds", "warmup_topk", "vote_voxel_sizes", "connect_dists"),
    "gc": ("assign_iou", "release_pos_iou", "release_neg_iou"),
}
_FSD_PRESETS = ("small", "waymo", "waymo_fsdpp", "waymo_sst", "av2", "av2_fsdpp", "av2_seg_pretrain")


@pytest.mark.parametrize("name", _FSD_PRESETS)
def test_packaged_presets_key_every_per_class_setting_by_class_name(name: str) -> None:
    import yaml

    path = Path(__file__).resolve().parents[1] / f"src/fsd/configs/{name}.yaml"
    model = yaml.safe_load(path.read_text())["model"]
    names = list(model["class_names"])
    for section, keys in _PER_CLASS.items():
        for key in keys:
            value = model[section][key]
            assert isinstance(value, dict) and list(value) == names, f"{name}: model.{section}.{key}"
    assert all(isinstance(c, str) for c in model["gc"]["corner_classes"]), f"{name}: gc.corner_classes"


@pytest.mark.parametrize("name", _FSD_PRESETS)
def test_reordered_class_names_keep_each_class_value(name: str) -> None:
    base = load_run_config(name).model
    names = list(base.class_names)
    order = names[::-1]
    moved = load_run_config(name, [f"model.class_names=[{', '.join(order)}]"]).model
    assert moved.class_names == tuple(order)
    for section, keys in _PER_CLASS.items():
        for key in keys:
            before = dict(zip(names, getattr(getattr(base, section), key)))
            after = dict(zip(order, getattr(getattr(moved, section), key)))
            assert before == after, f"{name}: model.{section}.{key}"
    corner = [names[i] for i in base.gc.corner_classes]
    assert [order[i] for i in moved.gc.corner_classes] == corner


def test_reordered_class_names_keep_the_class_groups() -> None:
    base = load_run_config("av2").model
    order = list(base.class_names)[::-1]
    moved = load_run_config("av2", [f"model.class_names=[{', '.join(order)}]"]).model

    def by_name(cfg: FSDConfig) -> list[list[str]]:
        return [[cfg.class_names[i] for i in members] for members in cfg.group_members()]

    assert by_name(moved) == by_name(base) == [list(g.classes) for g in base.class_groups]
    assert [len(m) for m in base.group_members()] == [1, 4, 6, 9, 5, 1]
    # every class of a group keeps the group's thresholds under the new order
    for cfg in (base, moved):
        for members in cfg.group_members():
            assert len({cfg.grouping.score_thresholds[i] for i in members}) == 1
    with pytest.raises(ConfigError, match="unknown class name"):
        load_run_config("av2", ["model.class_names=[A, B]"])
