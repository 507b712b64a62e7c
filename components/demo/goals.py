"""A scripted goal sender: sends the mission's list of :class:`MoveGoal` one at a time, each after
the previous one's result, then says done. For tests and for driving the arm by hand."""
from __future__ import annotations

from pydantic import Field

from runtime.node import Node, NodeConfig
from schemas.robot import MoveGoal, MoveResult


class GoalSequence(Node):
    class Config(NodeConfig):
        goals: list[dict] = Field(min_length=1, description="MoveGoal fields, without header")
        start_after_s: float = Field(0.3, ge=0)

    inputs = {"result": MoveResult}
    outputs = {"goal": MoveGoal}
    timers = {"kick": 0.3}

    def setup(self) -> None:
        self.goals = [MoveGoal.model_validate(g) for g in self.config.goals]
        self.index = -1
        self.timers = {"kick": max(self.config.start_after_s, 0.01)}
        self.results: list[str] = []

    def on_kick(self) -> None:
        if self.index < 0:
            self._next()

    def _next(self) -> None:
        self.index += 1
        if self.index < len(self.goals):
            self.publish("goal", self.goals[self.index])
        else:
            self.done(", ".join(self.results))

    def on_result(self, msg: MoveResult) -> None:
        if 0 <= self.index < len(self.goals) and msg.goal_id == self.goals[self.index].goal_id:
            self.results.append(f"{msg.goal_id}: {msg.status}")
            self._next()
