"""The planner service: answers IK and motion-plan queries for the cell's robot over the bus.

Consumes the arms' joint states (so that a query may start from the current state) and the queries
``topics.IK`` (``proto.IkRequest``), ``topics.PLAN`` (``proto.PlanRequest``) and ``topics.CHECK``
(``proto.PathCheckRequest``: does a running motion still keep clear of the worker) at
``hrc/{cell}/{name}/ik``, ``.../plan`` and ``.../check``; produces their answers (``proto.IkReply``,
``proto.PlanReply``, ``proto.PathCheckReply``). A request that does not decode gets an error reply; one that decodes but cannot be
acted on gets an answer with ``success`` false and the reason.
"""

from __future__ import annotations

import time

from common.service import Service, run_service
from proto import topics
from services.planner.config import PORTS, Config
from services.planner.core import Planner


SLOW_S = 1.0
"""An answer that took longer than this is logged, s (the task waits 2 s for one)."""


class PlannerService(Service[Config]):
    ports = PORTS
    Config = Config

    def configure(self) -> None:
        self.core = Planner(self.config)
        self.detail = (f"{self.config.robot}: {self.core.default_planner}, "
                       f"self-collision pairs from {self.core.geometry.pairs_source}")  # fmt: skip
        self.log.info("%s", self.detail)

    def activate(self) -> None:
        self._warned_state = False
        self._sub = self.subscribe_input("joint_state", callback=self._on_joint_state)
        self.bus.serve(self.bus.key(topics.IK), topics.IK.request, self._answer(topics.IK, self.core.ik))
        self.bus.serve(self.bus.key(topics.PLAN), topics.PLAN.request, self._answer(topics.PLAN, self.core.plan))
        self.bus.serve(self.bus.key(topics.CHECK), topics.CHECK.request, self._answer(topics.CHECK, self.core.check))

    def _on_joint_state(self, key: str, msg) -> None:
        if not self.core.update_joint_state(msg) and not self._warned_state:
            self._warned_state = True  # once: a robot mismatch would say the same at every state
            self.log.warning("joint states on %s (arm %r, joints %s) are not of a %s arm: is the cell's robot the "
                             "planner's (config robot)?", key, msg.arm, msg.names, self.config.robot)  # fmt: skip

    def _answer(self, query: topics.Query, handler):
        def answer(request):
            t0 = time.perf_counter()
            reply = handler(request)
            took = time.perf_counter() - t0
            if not reply.success:
                self.log.info("%s for the %s arm failed after %.2f s: %s (%s)", query.name, request.arm, took,
                              reply.failure, reply.reason)  # fmt: skip
            elif took > SLOW_S:
                self.log.info("%s for the %s arm took %.2f s (%d obstacles, %d collision checks)", query.name,
                              request.arm, took, len(request.obstacles), getattr(reply, "collision_checks", 0))  # fmt: skip
            return reply

        return answer

    def deactivate(self) -> None:
        if self._sub is not None:
            self._sub.close()


def main(argv: list[str] | None = None) -> int:
    return run_service(PlannerService, argv)


if __name__ == "__main__":
    raise SystemExit(main())
