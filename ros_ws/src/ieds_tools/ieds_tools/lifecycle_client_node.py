"""An outside lifecycle client: the ``lifecycle_msgs`` services of the managed nodes.

What ``ros2 lifecycle get/set/list`` does, for machines without the ``ros2`` CLI, and what the
launcher uses to bring its managed nodes (plant_node, bridge_node) up: a small rclpy node on
its own context and domain (LOCALHOST discovery) that calls ``/<node>/get_state``,
``/<node>/change_state`` and ``/<node>/get_available_transitions``.

Usage::

    with LifecycleClient(domain_id=42) as lc:
        lc.wait_for("bridge_node", 10.0)
        lc.change_state("bridge_node", "configure")
        lc.change_state("bridge_node", "activate")
        lc.get_state("bridge_node")          # 'active'
"""
from __future__ import annotations

import time
from typing import Any

import rclpy
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.utilities import try_shutdown

from ieds_common.environment import ensure_local_discovery
from ieds_tools.errors import LifecycleError

#: Transition labels of the lifecycle_msgs state machine accepted by :meth:`change_state`.
TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")

#: The state each transition ends in when it succeeds.
TARGET_STATE = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
                "cleanup": "unconfigured", "shutdown": "finalized"}

#: A query (get_state, get_available_transitions) unanswered this long is sent again [s].
#: Fast DDS drops a response when the server has not yet matched the client's response reader
#: (``failed to send response (timeout): client will not receive response``, rmw_fastrtps
#: waits 100 ms for it): on a loaded machine that happens to the first request of a client.
RESEND_S = 0.25
#: How often a wait for a service looks again [s].
POLL_S = 0.01


class LifecycleClient:
    """Calls the lifecycle services of managed nodes.

    Args:
        domain_id: ROS domain of the nodes (the launcher prints it; ``ROS_DOMAIN_ID``).
        name: this client's node name.
    """

    def __init__(self, domain_id: int, name: str = "ieds_lifecycle_client") -> None:
        ensure_local_discovery()
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(domain_id),
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._clients: dict[str, Any] = {}

    def __enter__(self) -> LifecycleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.ctx.ok():
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
            try_shutdown(context=self.ctx)

    # -- plumbing --
    @staticmethod
    def _wait_service(cli: Any, timeout_s: float) -> bool:
        """``Client.wait_for_service`` polling every :data:`POLL_S` (rclpy's sleeps 0.25 s
        between looks: up to a quarter second of a launch's start-up per call)."""
        end = time.monotonic() + timeout_s
        while not cli.service_is_ready():
            if time.monotonic() >= end or not cli.context.ok():
                return bool(cli.service_is_ready())
            time.sleep(POLL_S)
        return True

    def _client(self, srv_type: type, service: str) -> Any:
        cli = self._clients.get(service)
        if cli is None:
            cli = self._clients[service] = self.node.create_client(srv_type, service)
        return cli

    def _call(self, srv_type: type, service: str, request: Any, timeout_s: float,
              resend: bool = True) -> Any:
        """Call ``service``; ``resend``: send the (idempotent) request again while unanswered
        (after :data:`RESEND_S`, then twice as long each time), within ``timeout_s``. Every
        request sent stays pending and the first answer to any of them counts: a node that
        takes longer than the resend interval to answer (a busy real-time loop) is still heard.
        """
        cli = self._client(srv_type, service)
        end = time.monotonic() + timeout_s
        if not self._wait_service(cli, timeout_s):
            raise LifecycleError(f"service {service} not available within {timeout_s:.1f} s "
                                 f"(node not running, or another ROS_DOMAIN_ID?)")
        futures: list[Any] = []
        wait_s = RESEND_S
        try:
            while True:
                fut = cli.call_async(request)
                futures.append(fut)
                left = end - time.monotonic()
                self.executor.spin_until_future_complete(
                    fut, timeout_sec=max(0.0, min(left, wait_s) if resend else left))
                for f in futures:
                    if f.done():
                        return f.result()
                if not resend or time.monotonic() >= end:
                    raise LifecycleError(f"service {service}: no answer within "
                                         f"{timeout_s:.1f} s")
                wait_s *= 2.0
        finally:
            for f in futures:
                if not f.done():
                    cli.remove_pending_request(f)

    # -- the services --
    def wait_for(self, node: str, timeout_s: float = 10.0) -> None:
        """Wait until the node's lifecycle services are served (raises
        :class:`LifecycleError`). The clients of all three are made at once, so their
        discovery runs side by side instead of one call after the other."""
        clients = [self._client(GetState, f"/{node}/get_state"),
                   self._client(ChangeState, f"/{node}/change_state"),
                   self._client(GetAvailableTransitions,
                                f"/{node}/get_available_transitions")]
        end = time.monotonic() + timeout_s
        for cli in clients:
            if not self._wait_service(cli, max(0.0, end - time.monotonic())):
                raise LifecycleError(f"{node}: no lifecycle services within {timeout_s:.1f} s "
                                     f"(not running, not a managed node, or another "
                                     f"ROS_DOMAIN_ID?)")

    def get_state(self, node: str, timeout_s: float = 5.0) -> str:
        """The node's current state label (``unconfigured``, ``inactive``, ``active``...)."""
        r = self._call(GetState, f"/{node}/get_state", GetState.Request(), timeout_s)
        return str(r.current_state.label)

    def available_transitions(self, node: str, timeout_s: float = 5.0) -> list[str]:
        """Labels of the transitions possible from the node's current state."""
        r = self._call(GetAvailableTransitions, f"/{node}/get_available_transitions",
                       GetAvailableTransitions.Request(), timeout_s)
        return [str(t.transition.label) for t in r.available_transitions]

    def change_state(self, node: str, transition: str, timeout_s: float = 30.0) -> str:
        """Trigger ``transition`` (a :data:`TRANSITIONS` label); returns the new state.

        Raises:
            LifecycleError: an unknown label, a transition not possible from the current
                state, or one the node refused (its log has the reason), naming the state.
        """
        if transition not in TRANSITIONS:
            raise LifecycleError(f"transition must be one of {', '.join(TRANSITIONS)}, got "
                                 f"{transition!r}")
        before = self.get_state(node)
        possible = self.available_transitions(node)
        if transition not in possible:
            raise LifecycleError(f"{node}: {transition} is not possible from {before} "
                                 f"(possible: {', '.join(possible) or 'none'})")
        req = ChangeState.Request()
        req.transition.label = transition
        try:       # not idempotent: sent once; a lost answer is judged by the state reached
            r = self._call(ChangeState, f"/{node}/change_state", req, timeout_s, resend=False)
        except LifecycleError:
            after = self.get_state(node)
            if after == TARGET_STATE[transition]:
                return after                  # it happened; only the answer was lost
            raise
        after = self.get_state(node)
        if not r.success:
            raise LifecycleError(f"{node}: {transition} failed, the node stays {after} (the "
                                 f"reason is in its log)")
        return after

    def services(self, node: str, namespace: str = "/", timeout_s: float = 5.0
                 ) -> dict[str, list[str]]:
        """The node's services and their types, as the graph reports them (waits up to
        ``timeout_s`` for the node to be discovered: its services can be seen first)."""
        from rclpy.node import NodeNameNonExistentError

        end = time.monotonic() + timeout_s
        while True:
            try:
                found = self.node.get_service_names_and_types_by_node(node, namespace)
            except NodeNameNonExistentError:
                if time.monotonic() >= end:
                    raise LifecycleError(f"{node}: not in the ROS graph within "
                                         f"{timeout_s:.1f} s") from None
                self.executor.spin_once(timeout_sec=0.05)
                continue
            return {name: list(types) for name, types in found}


__all__ = ["TRANSITIONS", "LifecycleClient"]
