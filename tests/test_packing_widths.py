"""The layout keeps every robot's duals in one half block up to V = 50:
the public point's resolution follows the stop tolerance, so slots do not carry bits of
resolution the problem does not use."""

from __future__ import annotations

import pytest

from pmpc.control.qp import PlatoonParams, build_qp
from pmpc.packing import default_y_frac_bits, plan_qp_layout



def test_y_resolution_follows_delta():
    assert default_y_frac_bits(build_qp(PlatoonParams(4).scaled(1 / 20))) == 34  # robot scale: as before
    assert default_y_frac_bits(build_qp(PlatoonParams(4))) == 30                 # full scale


@pytest.mark.parametrize("V", [4, 20, 50])
@pytest.mark.parametrize("variant", ["full-hard", "full-soft", "robot-soft"])
def test_every_robot_owns_one_half_block(V, variant):
    scale, kind = variant.split("-")
    p = PlatoonParams(V).soft() if kind == "soft" else PlatoonParams(V)
    qp = build_qp(p.scaled(1 / 20) if scale == "robot" else p)
    lay = plan_qp_layout(qp, 2048)
    assert lay.mode == "half"
    assert [len(lay.blocks_of(i)) for i in range(V)] == [1] * V
