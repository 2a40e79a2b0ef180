"""The pacing loop on a simulated clock: steps at 20 Hz x speed, pushes at the update rate
whatever the stepping does, no racing after a stall, auto-advance after the pause."""

import threading

import pytest

from kinbi.sim.timing import CONTROL_DT
from kinbi.viewer import pacing
from kinbi.viewer.stats import RateMeter


class Clock:
    """Wall time that only moves when the loop sleeps or a step costs time."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        assert 0 < dt <= pacing.MAX_SLEEP + 1e-12
        self.t += dt


class Episode:
    """A :class:`pacing.Paced` that logs when each call happened."""

    def __init__(self, clock: Clock, speed: float = 1.0, step_cost: float = 1e-3,
                 length: int | None = None):
        self.clock, self.speed, self.step_cost, self.length = clock, speed, step_cost, length
        self.playing, self.done, self.auto_advance = True, False, True
        self.done_at = 0.0
        self.active = RateMeter(clock=clock)
        self.steps: list[float] = []
        self.pushes: list[float] = []
        self.stats: list[float] = []
        self.advances: list[float] = []
        self.cost: dict[int, float] = {}  # step index -> its cost, if not step_cost
        self.episode_steps = 0

    def drain(self) -> None:
        pass

    def step(self) -> None:
        self.steps.append(self.clock.t)
        self.clock.t += self.cost.get(len(self.steps) - 1, self.step_cost)
        self.episode_steps += 1
        if self.length is not None and self.episode_steps >= self.length:
            self.done, self.done_at = True, self.clock.t

    def advance(self) -> None:
        self.advances.append(self.clock.t)
        self.done, self.episode_steps = False, 0

    def publish(self, now: float) -> None:
        self.pushes.append(now)

    def write_stats(self, now: float) -> None:
        self.stats.append(now)


def _run(episode: Episode, seconds: float, update_rate: float = 40.0) -> None:
    clock = episode.clock
    pacing.run(episode, update_rate, [threading.Event()], duration=seconds, clock=clock,
               sleep=clock.sleep)


@pytest.mark.parametrize("speed", [0.5, 1.0, 4.0])
def test_steps_follow_the_wall_clock_and_pushes_the_update_rate(speed):
    episode = Episode(Clock(), speed=speed)
    _run(episode, 10.0)
    assert len(episode.steps) == pytest.approx(10.0 * speed / CONTROL_DT, abs=2)
    assert len(episode.pushes) == pytest.approx(400, abs=2)
    assert len(episode.stats) == pytest.approx(10.0 / pacing.STATS_EVERY, abs=1)
    gaps = [b - a for a, b in zip(episode.steps, episode.steps[1:], strict=False)]
    assert max(gaps) <= CONTROL_DT / speed + pacing.MAX_SLEEP
    assert episode.active.total == pytest.approx(10.0, abs=0.06)  # played all the time


def test_max_speed_steps_back_to_back_and_still_pushes_on_schedule():
    episode = Episode(Clock(), speed=float("inf"), step_cost=2e-3)
    _run(episode, 2.0)
    assert len(episode.steps) == pytest.approx(2.0 / 2e-3, rel=0.02)
    assert len(episode.pushes) == pytest.approx(80, abs=2)


def test_after_a_stall_the_schedule_skips_ahead_instead_of_racing():
    episode = Episode(Clock())
    episode.cost[20] = 10 * CONTROL_DT  # step 20 takes ten periods
    _run(episode, 3.0)
    end = episode.steps[20] + 10 * CONTROL_DT
    burst = [t for t in episode.steps if end <= t < end + 0.01]  # back to back (1 ms each)
    assert 1 <= len(burst) <= 3  # at most two periods are caught up, not ten
    later = [t for t in episode.steps if end + 0.01 <= t < end + 1.01]
    assert len(later) == pytest.approx(1.0 / CONTROL_DT, abs=1)


def test_paused_no_steps_but_pushes_go_on():
    episode = Episode(Clock())
    episode.playing = False
    _run(episode, 1.0)
    assert episode.steps == [] and episode.active.total == 0.0
    assert len(episode.pushes) == pytest.approx(40, abs=1)


def test_an_ended_episode_moves_on_after_the_pause_if_auto_advance():
    episode = Episode(Clock(), speed=2.0, length=10)
    _run(episode, 3.0)
    assert len(episode.advances) >= 2
    first_end = episode.steps[9] + episode.step_cost
    assert episode.advances[0] - first_end == pytest.approx(pacing.ADVANCE_AFTER / 2.0,
                                                            abs=pacing.MAX_SLEEP + 1e-9)
    held = Episode(Clock(), length=10)
    held.auto_advance = False
    _run(held, 3.0)
    assert held.advances == [] and len(held.steps) == 10 and held.done


def test_a_stop_event_ends_the_loop():
    clock = Clock()
    episode = Episode(clock)
    stop = threading.Event()
    episode.write_stats = lambda now: stop.set() if now - 100.0 >= 1.0 else None
    pacing.run(episode, 40.0, [threading.Event(), stop], clock=clock, sleep=clock.sleep)
    assert clock.t - 100.0 == pytest.approx(1.0, abs=0.06)
