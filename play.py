"""Drive a SafeShare env yourself, with the keyboard or a gamepad, under a safety filter.

    python play.py --env Box-v0 --filter state [--record NAME] [--seconds S] [--device keyboard|gamepad]

Keys: arrows or WASD move the stick (rate-limited; it returns to centre when released), SPACE or
P pauses, R restarts (a new episode, the next seed), F or TAB cycles the filter live (the given
spec, then every registered filter, then none), ESC or Q quits. A gamepad's left stick (axes 0
and 1) is the stick, with a dead zone. At every episode's end a summary is printed: violations,
interventions and the time under the controller's authority.

``--record NAME`` writes every episode to the Minari dataset ``safeshare/<Env>/<NAME>-v0``
(:mod:`agents.drives`), in Minari's data path (``MINARI_DATASETS_PATH``); replay it under any
filter with ``python evaluate.py --env Box-v0 --operator minari:safeshare/Box/NAME-v0``.
Episode ``k`` of a drive is reset with seed ``--seed + k``.

Needs ``pip install -e ".[play]"`` (pygame, minari). Headless (``SDL_VIDEODRIVER=dummy``) it
runs without a screen: the tests drive it with pygame events posted from :func:`run`'s hook.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import safeshare_env  # noqa: F401  (registers the ids)
from agents.stick import GamepadStick, KeyboardStick
from evaluation.runner import DEFAULT_FILTER_KWARGS, parse_filter_spec, resolve_env_id
from safeshare_env.filters import FILTERS, make_filter
from safeshare_env.window import FrameWindow, import_pygame

__all__ = ["PlayConfig", "EpisodeSummary", "PlaySession", "run", "main"]


@dataclass
class PlayConfig:
    """What ``play.py`` runs (its command line)."""

    env: str = "safeshare/Box-v0"
    filter: str = "state"
    """the first filter's spec (NAME or NAME[key=value,...], or none)"""
    record: str | None = None
    """record to the Minari dataset safeshare/<Env>/<record>-v0"""
    seconds: float | None = None
    """end the drive after this much simulated time (None: at quit)"""
    device: str = "keyboard"
    seed: int = 0
    """episode k is reset with seed + k"""
    realtime: bool = True
    """pace the steps at the env's dt (False: as fast as they run, for tests)"""
    screenshot: str | None = None
    """save the last frame shown as a PNG here"""


@dataclass
class EpisodeSummary:
    """What a person's episode did (printed at its end)."""

    seed: int
    steps: int = 0
    violating_inner_steps: int = 0
    violating_steps: int = 0
    interventions: int = 0
    """times the filter took over (a step intervened after one that did not)"""
    controller_steps: int = 0
    """steps the filter intervened in"""
    dt: float = 0.05
    filters: list[str] = field(default_factory=list)
    ended: str = "time limit"

    @property
    def controller_time_s(self) -> float:
        return self.controller_steps * self.dt

    def line(self) -> str:
        return (f"episode seed {self.seed} ({self.ended}): {self.steps * self.dt:.2f} s, "
                f"{self.violating_inner_steps} violating inner steps in {self.violating_steps} steps, "
                f"{self.interventions} interventions, {self.controller_time_s:.2f} s under the controller's authority "
                f"({100.0 * self.controller_steps / max(self.steps, 1):.1f}%), filters {', '.join(self.filters)}")


_DIRECTIONS = {"K_LEFT": "left", "K_a": "left", "K_RIGHT": "right", "K_d": "right",
               "K_UP": "up", "K_w": "up", "K_DOWN": "down", "K_s": "down"}


class PlaySession:
    """One drive: the env, the filters to cycle, the device, the recorder and the window.

    Raises:
        ValueError: an unknown env, filter spec or device, ``seconds <= 0``, or a bad record name.
        ImportError: pygame (or, recording, minari) is not installed.
    """

    def __init__(self, config: PlayConfig, out: Callable[[str], None] = print) -> None:
        if config.device not in ("keyboard", "gamepad"):
            raise ValueError(f"--device must be 'keyboard' or 'gamepad', got {config.device!r}")
        if config.seconds is not None and not config.seconds > 0:
            raise ValueError(f"--seconds must be > 0, got {config.seconds!r}")
        self.pg = import_pygame()
        self.config = config
        self.out = out
        self.env_id = resolve_env_id(config.env)
        first = config.filter.strip()
        parse_filter_spec(first)  # checked before anything is built
        self.filters = [first] + [f for f in [*FILTERS, "none"] if f != first]
        self.env: Any = gym.make(self.env_id, render_mode="rgb_array")
        self.base = self.env.unwrapped
        self.filter_index = 0
        self.base.set_input_law(self._law(first))
        self.recorder = None
        if config.record is not None:
            from agents.drives import DriveRecorder

            self.recorder = DriveRecorder(self.env, config.record, lambda: self.filter_index)
            self.env = self.recorder.env
        pg = self.pg
        pg.display.init()
        self.window = FrameWindow(f"SafeShare play: {self.env_id}", 1.0 / self.base.dt if config.realtime else 0.0)
        self.keys = {getattr(pg, k): d for k, d in _DIRECTIONS.items()}
        self.keyboard = KeyboardStick()
        self.gamepad = GamepadStick()
        self.joysticks: list[Any] = []
        if config.device == "gamepad":
            pg.joystick.init()
            self.joysticks = [pg.joystick.Joystick(i) for i in range(pg.joystick.get_count())]
            if not self.joysticks:
                out("no gamepad found yet: plug one in (its axis events are read as they come)")
        self.held: set[str] = set()
        self.paused = False
        self.summaries: list[EpisodeSummary] = []
        self.last_frame: np.ndarray | None = None

    # -- filters --------------------------------------------------------------------------------
    def _law(self, spec: str) -> Any:
        name, kw = parse_filter_spec(spec)
        if name is None:
            return None
        law = make_filter(name, self.base, **{**DEFAULT_FILTER_KWARGS.get((self.env_id, name), {}), **kw})
        law.label = spec
        return law

    def cycle_filter(self) -> str:
        """Hand the drive over to the next filter that accepts the current state; its spec."""
        for _ in range(len(self.filters)):
            self.filter_index = (self.filter_index + 1) % len(self.filters)
            spec = self.filters[self.filter_index]
            try:
                self.base.hand_over(self._law(spec))
            except (TypeError, ValueError) as exc:
                self.out(f"filter {spec} refuses this state ({exc}); trying the next")
                continue
            self.out(f"filter: {spec}")
            return spec
        raise RuntimeError("no filter accepted the state, not even 'none'")  # pragma: no cover

    # -- episodes -------------------------------------------------------------------------------
    def _start(self, seed: int) -> tuple[Any, EpisodeSummary]:
        self.keyboard.reset()
        self._intervened = False
        obs, _ = self.env.reset(seed=seed)
        return obs, EpisodeSummary(seed=seed, dt=float(self.base.dt), filters=[self.filters[self.filter_index]])

    def _end(self, summary: EpisodeSummary, ended: str) -> None:
        summary.ended = ended
        self.summaries.append(summary)
        self.out(summary.line())

    def _stick(self) -> np.ndarray:
        if self.config.device == "keyboard":
            return self.keyboard.update(self.held, float(self.base.dt))
        return self.gamepad.stick()

    def _events(self) -> dict[str, bool]:
        """Read pygame's events; what they ask for (quit, restart, cycle)."""
        pg, asks = self.pg, {"quit": False, "restart": False, "cycle": False}
        for ev in pg.event.get():
            if ev.type == pg.QUIT:
                asks["quit"] = True
            elif ev.type == pg.KEYDOWN:
                if ev.key in self.keys:
                    self.held.add(self.keys[ev.key])
                elif ev.key in (pg.K_ESCAPE, pg.K_q):
                    asks["quit"] = True
                elif ev.key in (pg.K_SPACE, pg.K_p):
                    self.paused = not self.paused
                    self.out("paused" if self.paused else "resumed")
                elif ev.key == pg.K_r:
                    asks["restart"] = True
                elif ev.key in (pg.K_f, pg.K_TAB):
                    asks["cycle"] = True
            elif ev.type == pg.KEYUP and ev.key in self.keys:
                self.held.discard(self.keys[ev.key])
            elif ev.type == pg.JOYAXISMOTION:
                self.gamepad.move(int(ev.axis), float(ev.value))
            elif ev.type == pg.JOYDEVICEADDED and self.config.device == "gamepad":
                try:
                    self.joysticks.append(pg.joystick.Joystick(ev.device_index))
                    self.out("gamepad connected")
                except pg.error:
                    pass
            elif ev.type == pg.JOYDEVICEREMOVED:
                self.gamepad.reset()
        return asks

    def _show(self, banner: str | None = None) -> None:
        self.last_frame = self.base.render_frame(banner)
        self.window.show(self.last_frame, pump=False)

    def run(self, before_frame: Callable[[int], None] | None = None) -> list[EpisodeSummary]:
        """Drive until quit or ``seconds`` of simulated time; returns the episodes' summaries.

        ``before_frame(k)`` is called before frame ``k``'s events are read (the tests post
        pygame events there).
        """
        seed, t_total, k = self.config.seed, 0.0, 0
        obs, summary = self._start(seed)
        self._show()
        try:
            while True:
                if before_frame is not None:
                    before_frame(k)
                k += 1
                asks = self._events()
                if asks["quit"]:
                    self._end(summary, "quit")
                    break
                if asks["cycle"]:
                    spec = self.cycle_filter()
                    if spec not in summary.filters:
                        summary.filters.append(spec)
                if asks["restart"]:
                    self._end(summary, "restarted")
                    seed += 1
                    obs, summary = self._start(seed)
                    self.out(f"restart: seed {seed}")
                if self.paused:
                    self._show("PAUSED (space to resume)")
                    continue
                obs, _, term, trunc, info = self.env.step(self._stick().astype(np.float32))
                t_total += float(self.base.dt)
                self._count(summary, info)
                done_time = self.config.seconds is not None and t_total >= self.config.seconds - 1e-9
                if term or trunc:
                    self._end(summary, "terminated" if term else "time limit")
                    if done_time:
                        break
                    seed += 1
                    obs, summary = self._start(seed)
                elif done_time:
                    self._end(summary, "--seconds reached")
                    break
                self._show()
        finally:
            self._finish()
        return self.summaries

    def _count(self, s: EpisodeSummary, info: dict[str, Any]) -> None:
        s.steps += 1
        s.violating_inner_steps += int(info["inner_violations"])
        s.violating_steps += int(info["inner_violations"] > 0)
        iv = bool(info["intervened"])
        s.controller_steps += iv
        s.interventions += iv and not self._intervened
        self._intervened = iv

    def _finish(self) -> None:
        if self.config.screenshot and self.last_frame is not None:
            from PIL import Image

            Image.fromarray(self.last_frame).save(self.config.screenshot)
            self.out(f"wrote {self.config.screenshot}")
        if self.recorder is not None and self.summaries:
            meta = {"env_id": self.env_id, "filters": self.filters, "filter": self.filters[0],
                    "device": self.config.device, "seed": self.config.seed, "dt": float(self.base.dt),
                    "episodes": len(self.summaries)}
            ds = self.recorder.finish(meta)
            self.out(f"recorded {ds.total_episodes} episode(s), {ds.total_steps} steps, to Minari dataset "
                     f"{self.recorder.dataset_id} (replay: python evaluate.py --env {self.env_id} "
                     f"--operator minari:{self.recorder.dataset_id})")
        self.window.close()
        self.env.close()


def run(config: PlayConfig, before_frame: Callable[[int], None] | None = None,
        out: Callable[[str], None] = print) -> list[EpisodeSummary]:
    """Build a :class:`PlaySession` for ``config`` and drive it (see :meth:`PlaySession.run`)."""
    return PlaySession(config, out).run(before_frame)


def main(argv: list[str] | None = None) -> int:
    """The command line (``python play.py --help``)."""
    p = argparse.ArgumentParser(prog="play.py", description=__doc__.split("\n\n")[0],
                                epilog="keys: arrows/WASD stick, SPACE/P pause, R restart, F/TAB cycle filter, ESC/Q quit")
    d = PlayConfig()
    p.add_argument("--env", default=d.env, metavar="ID", help="env id (Box-v0 is safeshare/Box-v0; default %(default)s)")
    p.add_argument("--filter", default=d.filter, metavar="SPEC",
                   help=f"the first filter: none, {', '.join(FILTERS)}, or NAME[key=value,...] (default %(default)s)")
    p.add_argument("--record", default=None, metavar="NAME", help="record to the Minari dataset safeshare/<Env>/NAME-v0")
    p.add_argument("--seconds", type=float, default=None, metavar="S", help="end after S s of simulated time")
    p.add_argument("--device", default=d.device, choices=("keyboard", "gamepad"), help="input (default %(default)s)")
    p.add_argument("--seed", type=int, default=d.seed, help="episode k is reset with seed + k (default %(default)s)")
    p.add_argument("--no-wait", action="store_true", help="do not pace the steps at the env's dt (scripted drives)")
    p.add_argument("--screenshot", default=None, metavar="PNG", help="save the last frame as a PNG")
    ns = p.parse_args(argv)
    cfg = PlayConfig(env=ns.env, filter=ns.filter, record=ns.record, seconds=ns.seconds, device=ns.device,
                     seed=ns.seed, realtime=not ns.no_wait, screenshot=ns.screenshot)
    try:
        run(cfg)
    except (ValueError, ImportError) as exc:
        p.error(str(exc))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    sys.exit(main())
