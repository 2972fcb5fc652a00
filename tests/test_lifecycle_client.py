"""The lifecycle client against a node slower to answer than the client's resend interval
(a busy real-time loop serves its services between periods): the first request's answer still
counts, and the request is resent a few times only, not every 0.25 s."""
from __future__ import annotations

import threading
import time

import pytest
import rclpy
from lifecycle_msgs.msg import State
from lifecycle_msgs.srv import GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from ieds_tools.lifecycle_client_node import RESEND_S, LifecycleClient

pytestmark = pytest.mark.ros

ANSWER_AFTER_S = 4 * RESEND_S     # longer than the resend interval, well inside the timeout


def test_a_slow_answer_is_heard_and_requests_back_off(ros_domain_id) -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("slow_node", context=ctx)
    served: list[float] = []

    def get_state(req: GetState.Request, resp: GetState.Response) -> GetState.Response:
        served.append(time.monotonic())
        time.sleep(ANSWER_AFTER_S)               # one request at a time, each this slow
        resp.current_state = State(id=State.PRIMARY_STATE_ACTIVE, label="active")
        return resp

    node.create_service(GetState, "/slow_node/get_state", get_state)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spin = threading.Thread(target=serve, daemon=True)
    spin.start()
    try:
        with LifecycleClient(ros_domain_id, "slow_test_client") as lc:
            t0 = time.monotonic()
            assert lc.get_state("slow_node", timeout_s=10.0) == "active"
            took = time.monotonic() - t0
        # the first request's answer: served once before the answer (plus what was resent in
        # the meantime, backing off: at 0.25, 0.75 s), not one request per 0.25 s
        assert took < 3 * ANSWER_AFTER_S + 1.0, took
        assert 1 <= len(served) <= 3, len(served)
    finally:
        stop.set()
        spin.join(2 * ANSWER_AFTER_S + 1.0)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
