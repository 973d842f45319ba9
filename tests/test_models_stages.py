"""FSD split into stages computes what the single-function model of commit cf14860 computed: for every
variant (plain, agg, nogc, fsd), the small preset and a Waymo-like config, two training steps' losses, the
parameters after them, the detections and the stage-1 proposals equal ``tests/data/fsd_reference.npz``
(written at cf14860 by ``tests/_fsd_reference.py``).

Bit-identical on the machine that wrote it; compared to float tolerance, since another CPU's vector width
changes the rounding of reductions (the discrete steps, thresholds and NMS, are far from those last bits on
this batch)."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest
import torch

from _fsd_reference import FIXTURE, cases, reference_batch, run_case
from fsd.models.fsd import FSD
from fsd.models.group_features import (
    MaxPooledFields,
    PointFieldsPerGroup,
    SIRFeatures,
    ccl_groups,
    point_groups,
)
from fsd.models.stages import Proposals


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as f:
        return {k: f[k] for k in f.files}


@pytest.mark.parametrize("name", list(cases()))
def test_losses_parameters_and_detections_match_the_reference(name: str, reference: dict[str, np.ndarray]):
    got = run_case(cases()[name])
    assert list(got["loss_keys"]) == list(reference[f"{name}/loss_keys"])
    np.testing.assert_allclose(got["losses"], reference[f"{name}/losses"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["params"], reference[f"{name}/params"], rtol=1e-6)
    for part in ("detections", "proposals"):
        ref = reference[f"{name}/{part}"]
        assert got[part].shape == ref.shape, part
        np.testing.assert_allclose(got[part], ref, rtol=1e-4, atol=1e-5, err_msg=part)


# sha1 of the sorted state-dict keys of each case at cf14860 (and their count): checkpoints written by the
# single-function model load into the staged one without a key remap.
STATE_DICT_KEYS = {
    "tiny_plain": (63, "3b63ba64b794f162e5f56b13e95eed495e4ee043"),
    "tiny_agg": (63, "3b63ba64b794f162e5f56b13e95eed495e4ee043"),
    "tiny_nogc": (91, "2099795f7201794a89debdbaf674929ff44e8686"),
    "tiny_fsd": (129, "57974bf05ec35d748e4de909fc2fa92f4e04960e"),
    "small": (168, "fd39ef93345af42bfc8feddc33cbeb95ad45bb8a"),
    "waymo_like": (196, "21d84eae7d3d7e0e9da82dd40b35dda79927c41a"),
}


@pytest.mark.parametrize("name", list(cases()))
def test_state_dict_keys_are_those_of_the_single_function_model(name: str):
    keys = sorted(FSD(cases()[name]).state_dict())
    assert (len(keys), hashlib.sha1("\n".join(keys).encode()).hexdigest()) == STATE_DICT_KEYS[name]


def test_variants_are_composed_in_the_constructor():
    parts = {}
    for name in ("tiny_plain", "tiny_agg", "tiny_nogc", "tiny_fsd"):
        model = FSD(cases()[name])
        parts[name] = (
            type(model.group_features),
            model.group_rule,
            model.sir is not None,
            model.gc is not None,
        )
    assert parts["tiny_plain"] == (PointFieldsPerGroup, point_groups, False, False)
    assert parts["tiny_agg"] == (MaxPooledFields, ccl_groups, False, False)
    assert parts["tiny_nogc"] == (SIRFeatures, ccl_groups, True, False)
    assert parts["tiny_fsd"] == (SIRFeatures, ccl_groups, True, True)


@pytest.mark.parametrize("handoff", ["attached_votes", "detached_codes"])
def test_point_fields_pool_into_named_views_of_one_buffer(handoff: str):
    cfg = cases()["tiny_fsd"]
    cfg = dataclasses.replace(cfg, seg=dataclasses.replace(cfg.seg, handoff=handoff))
    model = FSD(cfg).eval()
    batch = reference_batch(2)
    with torch.no_grad():
        pts, bidx = model.prepare(batch)
        points, _, vote_codes = model.segment(pts, bidx, model.encode(pts, model.voxelize(pts, bidx, 2)))
        pooled = model.pre_voxelize(points)
    k, n = 2, len(points)
    assert vote_codes.shape == (n, 3 * k) and points.votes.shape == (n, 3 * k)
    assert points.packed is None and pooled.packed is not None
    assert pooled.packed.shape == (len(pooled), model.field_channels)
    names = ["scaled_xyz", "channels", "seg_logits", "votes", "features"]
    if handoff == "detached_codes":
        # SIR reads the vote layer's codes in the votes' place (the release); grouping the metric votes
        torch.testing.assert_close(points.sir_votes, vote_codes)
        torch.testing.assert_close(points.votes, model.seg_head.decoded_votes(vote_codes))
        names.append("sir_votes")
    else:
        assert points.sir_votes is None and pooled.sir_votes is None
    # each pooled field is the per-pre-voxel mean of that field, and a view of the packed buffer
    cell = torch.floor((points.xyz - torch.tensor(cfg.point_range[:3])) / cfg.grouping.pre_voxel_size).long()
    ids = torch.unique(torch.cat([points.batch_idx[:, None], cell], 1), dim=0, return_inverse=True)[1]
    assert int(ids.max()) + 1 == len(pooled)
    for name in names:
        got = getattr(pooled, name)
        assert got.data_ptr() >= pooled.packed.data_ptr()
        mean = torch.zeros(len(pooled), got.shape[1]).index_add_(0, ids, getattr(points, name))
        mean /= torch.bincount(ids)[:, None]
        # match rows by their pooled xyz (the pooled order is the voxelizer's)
        order = torch.zeros(len(pooled), 3).index_add_(0, ids, points.xyz) / torch.bincount(ids)[:, None]
        perm = torch.cdist(pooled.xyz, order).argmin(dim=1)
        torch.testing.assert_close(got, mean[perm], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(pooled.stacked(), torch.cat(pooled.columns(), dim=1))
    # the votes of a (point, class) pair
    pi, ci = torch.tensor([0, 1, 1]), torch.tensor([1, 0, 1])
    want = torch.stack([pooled.votes[0, 3:6], pooled.votes[1, 0:3], pooled.votes[1, 3:6]])
    torch.testing.assert_close(pooled.class_votes(pi, ci), want)


def test_proposals_index_cat_and_move():
    p = Proposals(
        torch.arange(21.0).view(3, 7),
        torch.tensor([0.75, 0.25, 0.5]),
        torch.tensor([0, 1, 0]),
        torch.tensor([0, 0, 1]),
    )
    assert len(p) == 3
    sub = p[torch.tensor([2, 0])]
    assert sub.scores.tolist() == [0.5, 0.75] and sub.batch_idx.tolist() == [1, 0]
    masked = p[p.scores > 0.4]
    assert masked.labels.tolist() == [0, 0] and masked.boxes.shape == (2, 7)
    both = Proposals.cat([p, sub])
    assert len(both) == 5 and torch.equal(both.boxes[3:], sub.boxes)
    assert p.to("cpu").boxes.device.type == "cpu"
    with pytest.raises(ValueError, match="no proposals"):
        Proposals.cat([])


def test_sst_and_unet_share_the_encoder_interface():
    from fsd.models.encoders import build_encoder

    coords = torch.tensor([[0, 0, 1, 1], [0, 0, 2, 1], [1, 0, 1, 1]])
    feats = torch.randn(3, 5)
    for kind in ("sst", "unet"):
        enc_cfg = cases()["waymo_like"].encoder
        enc_cfg = dataclasses.replace(enc_cfg, kind=kind)  # type: ignore[arg-type]
        enc = build_encoder(5, enc_cfg, (4, 8, 8))
        out = enc(feats, coords, 2)
        assert out.shape == (3, enc.out_channels)


def test_cpu_prediction_repeats_at_two_threads_and_restores_the_mode() -> None:
    """With two threads some CPU kernel's reduction order varied between calls (10 of 15 repeats of a demo
    sweep differed in group correction); ``FSD.predict`` runs deterministic kernels on CPU, and leaves
    ``torch.use_deterministic_algorithms`` as it found it."""
    from _fsd_reference import _small, reference_batch

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        torch.manual_seed(0)
        model = FSD(_small())
        batch = reference_batch(len(model.config.class_names))
        before = torch.are_deterministic_algorithms_enabled()
        first = model.predict(batch)
        for _ in range(4):
            again = model.predict(batch)
            for a, b in zip(first, again, strict=True):
                assert torch.equal(a.boxes, b.boxes) and torch.equal(a.scores, b.scores)
        assert torch.are_deterministic_algorithms_enabled() == before
    finally:
        torch.set_num_threads(threads)
