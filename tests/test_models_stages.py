"""FSD split into stages computes what the single-function model of commit cf14860 computed: for every
variant (plain, agg, nogc, fsd), the small preset and a Waymo-like config, two training steps' losses, the
parameters after them, the detections and the stage-1 proposals equal ``tests/data/fsd_reference.npz``
(written at cf14860 by ``tests/_fsd_reference.py``).

Bit-identical on the machine that wrote it; compared to float tolerance, since another CPU's vector width
changes the rounding of reductions (the discrete steps, thresholds and NMS, are far from those last bits on
this batch)."""

from __future__ import annotations

import numpy as np
import pytest
from _fsd_reference import FIXTURE, cases, run_case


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
