"""A robot that joins while a step runs is welcomed to the next step, and that step's result
never reaches it (it would break its conversation). A robot whose new connection arrives
while its old one is not yet known dead, as after a failover, joins mid-step."""

from __future__ import annotations

import socket

from pmpc.provision import fleet_server_name, provision
from pmpc.wire.messages import Contribution, Join, StepResult, Welcome
from tests.test_coordinator_service import FLEET2, RawRobot, ServiceThread, _ctx, _store
from tests.test_packed_crypto import fixed_keys


def test_a_robot_joining_mid_step_gets_no_result_of_that_step(tmp_path) -> None:
    fleet = provision(FLEET2, tmp_path / "f", keypairs=fixed_keys(1024, 2), solver="fista")
    svc = ServiceThread([fleet.coordinator_dir], step_budget_ms=600)
    try:
        sni = fleet_server_name("platoon2-robot")

        def join(name):
            store = _store(fleet, name)
            peer = RawRobot(svc.address, _ctx(store), sni)
            peer.send(Join(fleet_id="platoon2-robot", robot=name, key_fingerprint=store.fingerprint))
            welcome = peer.recv()
            assert isinstance(welcome, Welcome)
            return peer, store, welcome

        r1, s1, w1 = join("r1")
        old_r2 = join("r2")  # kept open: its connection is not known dead
        n = int(s1.public_key.n)
        r1.send(Contribution(fleet_id="platoon2-robot", step=0, width=w1.ciphertext_width,
                             ciphertexts=tuple([n + 1] * w1.ciphertexts_per_contribution), mode="pmpc"))
        r2, _, w2 = join("r2")   # r2 again, on a new connection while step 0 waits for it: welcomed to step 1
        assert w2.next_step == 1
        result = r1.recv()                        # step 0 closes without r2's contribution
        assert isinstance(result, StepResult) and result.step == 0 and result.status == "degraded"
        r2.sock.settimeout(0.5)
        try:
            got = r2.recv()
        except socket.timeout:
            got = None
        assert got is None, got                   # no result (and no error) for a step r2 is not in
        del old_r2
    finally:
        svc.stop()
