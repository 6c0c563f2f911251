"""What every external simulator link does with its data, whatever the wire (pure).

An endpoint (``loader_rt.flight.udp``) decodes each datagram with its wire
format (FlightGear's FGNetFDM, X-Plane's RREF) into a :class:`LinkSample` or a
:class:`WireReject` and hands it to :meth:`LinkCore.receive`; once per frame
:meth:`LinkCore.frame` returns the :class:`~loader_rt.flight.model.FlightState`
the feel uses. In between, one place for:

- **plausibility** (``loader_rt.flight.plausibility``): a rejected sample is
  counted by kind and never used; a run of them makes the link suspect;
- **health** (``loader_rt.flight.fade``): no fresh good data holds the last
  state, then marks it stale, then fades the feel to the static feel (and
  back when data returns); a suspect link fades at once;
- **trim** (:class:`TrimTracker`): the simulator's trim is *read*, never
  imposed: ``pitch_trim_norm`` is the newest sample's (the peer's own field),
  and the trimmed load factor is measured as the first settled stretch of
  data, hands off, after the link (re)starts: the bob weight's 1-g reference
  and the summary's stick-force-per-g baseline;
- **events** (:class:`LinkEvent`, bounded) for lost, faded, back,
  implausible, restarted and unknown versions; **counters** for the summary
  and the metrics.

No I/O and no clock: times are arguments (the endpoint's receive time, the
loop's frame time).
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass

from loader_rt.flight.config import FlightConfig
from loader_rt.flight.fade import FadeParams, LinkHealth, fading, health_step
from loader_rt.flight.model import FlightState
from loader_rt.flight.plausibility import REJECTS, Claim, PlausibilityFilter, Verdict

EVENT_CAPACITY = 256
"""Link events waiting for the loop to take them (the oldest are dropped, counted)."""

IMPLAUSIBLE_EVENT_EVERY_S = 1.0
"""At most one ``implausible`` event per this interval (every reject is counted)."""


@dataclass(frozen=True, slots=True)
class LinkSample:
    """One decoded simulator sample, SI, the simulator's signs."""

    n_z_g: float
    calibrated_airspeed_m_per_s: float
    dynamic_pressure_pa: float
    altitude_m: float
    pitch_trim_norm: float
    """The simulator's pitch trim, normalised, FlightGear/JSBSim sign (+ nose down);
    NaN when the wire does not carry it (a real FlightGear's FGNetFDM)."""
    on_ground: bool
    elevator_norm: float = 0.0

    def claim(self) -> Claim:
        return Claim(self.n_z_g, self.calibrated_airspeed_m_per_s, self.dynamic_pressure_pa,
                     self.altitude_m)


@dataclass(frozen=True, slots=True)
class WireReject:
    """A datagram the wire format could not use (``kind``: short, oversize,
    version, nonfinite, malformed ...); ``version`` when it named one we do not read."""

    kind: str
    version: int | None = None


class LinkEventKind(enum.Enum):
    """What a link reports to the loop's event log (value: the text)."""

    LINK_LOST = "flight link lost: holding the last state"
    LINK_FADED = "flight link faded: fading to the static feel"
    LINK_BACK = "flight link back: fading the flight feel in"
    LINK_IMPLAUSIBLE = "implausible flight data rejected"
    LINK_RESTARTED = "simulator restarted: new stream accepted, trim measured again"
    LINK_VERSION = "unsupported packet version"


@dataclass(frozen=True, slots=True)
class LinkEvent:
    t_s: float
    kind: LinkEventKind
    detail: str = ""


class LinkState(enum.Enum):
    """The link's state (the metrics' state set)."""

    WAITING = "waiting"
    """No good data yet."""
    LIVE = "live"
    HELD = "held"
    """Stale: the last state held, the feel not yet fading."""
    FADED = "faded"
    """Fading (or faded) to the static feel."""


HANDS_OFF_NORM = 0.02
"""The pitch command (normalised) below which the stick counts as at rest: trimmed
flight is steady flight *hands off* (a held pull is steady too, and not trim)."""


class TrimTracker:
    """The trimmed load factor: the mean ``n_z`` of the first ``window_s`` of data
    whose spread stays within ``tolerance_g`` with the stick at rest all along
    (bounded memory; times given)."""

    def __init__(self, window_s: float = 1.0, tolerance_g: float = 0.02,
                 capacity: int = 4096) -> None:
        self.window_s = window_s
        self.tolerance_g = tolerance_g
        self._samples: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=capacity)
        self.n_z_g: float | None = None
        """The measured trim load factor (``None`` until settled)."""
        self.pitch_trim_norm: float | None = None
        """The simulator's trim when it settled."""
        self.settled_at_s: float | None = None

    def reset(self) -> None:
        """Measure again (a restarted simulator, data back after a loss)."""
        self._samples.clear()
        self.n_z_g = self.pitch_trim_norm = self.settled_at_s = None

    def add(self, t_s: float, n_z_g: float, pitch_trim_norm: float, *,
            hands_off: bool = True) -> None:
        if self.n_z_g is not None:
            return
        s = self._samples
        if not hands_off:  # a manoeuvre, however steady, is not the trimmed condition
            s.clear()
            return
        s.append((t_s, n_z_g, pitch_trim_norm))
        if max(v[1] for v in s) - min(v[1] for v in s) > self.tolerance_g:
            s.clear()  # not settled: the window starts again from this sample
            s.append((t_s, n_z_g, pitch_trim_norm))
            return
        if t_s - s[0][0] >= self.window_s * (1 - 1e-9) and len(s) >= 3:
            self.n_z_g = sum(v[1] for v in s) / len(s)
            self.pitch_trim_norm = pitch_trim_norm
            self.settled_at_s = t_s


class LinkCore:
    """Plausibility, health, trim, events and counters of one link (see module doc)."""

    def __init__(self, config: FlightConfig, period_s: float, *, name: str) -> None:
        self.name = name
        self.period_s = period_s
        self.plausibility = PlausibilityFilter(config.plausibility)
        self.fade = FadeParams(period_s, config.stale_after_frames, config.fade_after_s,
                               config.fade_s)
        # nothing received yet: fully faded out, and stale
        self.health = LinkHealth(frames_since_data=config.stale_after_frames, ramp=0.0,
                                 stale=True)
        self.counts: collections.Counter[str] = collections.Counter()
        self.versions: collections.Counter[int] = collections.Counter()
        """Datagrams of versions this link does not read, by version."""
        self.trim = TrimTracker()
        self.latest: LinkSample | None = None
        self.latest_at_s = 0.0
        self.first_at_s: float | None = None
        self.fresh = False
        self.state = LinkState.WAITING
        self.neutral_due = False
        """The fade just began: send neutral controls once (the endpoint clears it)."""
        self.hands_off = True
        """The stick is at rest (the endpoint sets it from the controls it sends)."""
        self._fading = False
        self._events: collections.deque[LinkEvent] = collections.deque(maxlen=EVENT_CAPACITY)
        self._last_implausible_event_s = -math.inf
        self._flight_state = FlightState(
            time_s=0.0, n_z_g=1.0, dynamic_pressure_pa=0.0, calibrated_airspeed_m_per_s=0.0,
            pitch_trim_norm=0.0, on_ground=False, stale=True, feel_blend=0.0)

    # ------------------------------------------------------------------ receive

    def _event(self, t_s: float, kind: LinkEventKind, detail: str = "") -> None:
        if len(self._events) == self._events.maxlen:
            self.counts["events_dropped"] += 1
        self._events.append(LinkEvent(t_s, kind, detail))

    def receive(self, result: LinkSample | WireReject, t_s: float) -> None:
        """One decoded datagram, received at ``t_s``."""
        if isinstance(result, WireReject):
            self.counts[result.kind] += 1
            if result.version is not None:
                if result.version not in self.versions:
                    self._event(t_s, LinkEventKind.LINK_VERSION,
                                f"{self.name}: version {result.version}")
                self.versions[result.version] += 1
            return
        verdict = self.plausibility.judge(result.claim(), t_s)
        if not verdict.accepted:
            self.counts[verdict.value] += 1
            self.counts["implausible"] += 1
            if t_s - self._last_implausible_event_s >= IMPLAUSIBLE_EVENT_EVERY_S:
                self._last_implausible_event_s = t_s
                self._event(t_s, LinkEventKind.LINK_IMPLAUSIBLE, (
                    f"{verdict.value}: n_z {result.n_z_g:.3g} g, "
                    f"{result.calibrated_airspeed_m_per_s / (1852 / 3600):.4g} kt, "
                    f"q {result.dynamic_pressure_pa:.4g} Pa, alt {result.altitude_m:.5g} m"))
            return
        if verdict is Verdict.RESTART:
            self.counts["restarts"] += 1
            self.trim.reset()
            self._event(t_s, LinkEventKind.LINK_RESTARTED, self.name)
        elif self.latest is not None and fading(self.fade, self.health.frames_since_data):
            self.trim.reset()  # back after a loss: the simulator may have been restarted
        self.counts["packets"] += 1
        if self.first_at_s is None:
            self.first_at_s = t_s
        self.latest, self.latest_at_s, self.fresh = result, t_s, True
        self.trim.add(t_s, result.n_z_g, result.pitch_trim_norm, hands_off=self.hands_off)

    # ------------------------------------------------------------------ frame

    def frame(self, now_s: float) -> FlightState:
        """This frame's state (held when stale, faded by the health)."""
        s = self.latest
        if s is None:  # nothing received yet: static feel
            self.counts["stale_frames"] += 1
            self._flight_state = FlightState(
                time_s=now_s, n_z_g=1.0, dynamic_pressure_pa=0.0,
                calibrated_airspeed_m_per_s=0.0, pitch_trim_norm=0.0, on_ground=False,
                stale=True, feel_blend=0.0)
            return self._flight_state
        fresh, self.fresh = self.fresh, False
        suspect = self.plausibility.suspect
        was_stale, was = self.health.stale, self.state
        self.health = h = health_step(self.fade, self.health, fresh, suspect=suspect)
        if h.stale:
            self.counts["stale_frames"] += 1
        fade_now = suspect or fading(self.fade, h.frames_since_data)
        if fade_now and not self._fading:
            self.counts["fades"] += 1
            self.neutral_due = True
            self._event(now_s, LinkEventKind.LINK_FADED, self.name + (
                ": implausible data" if suspect else
                f": no valid data for {h.frames_since_data * self.period_s:.3g} s"))
        self._fading = fade_now
        if h.stale and not was_stale and was is LinkState.LIVE:
            self._event(now_s, LinkEventKind.LINK_LOST, self.name + (
                f": {self.plausibility.run} implausible packets in a row" if suspect else
                f": no valid data for {h.frames_since_data} frames"))
        if not h.stale and was in (LinkState.HELD, LinkState.FADED):
            self._event(now_s, LinkEventKind.LINK_BACK, self.name)
        self.state = (LinkState.FADED if fade_now else
                      LinkState.HELD if h.stale else LinkState.LIVE)
        self._flight_state = FlightState(
            time_s=self.latest_at_s,
            n_z_g=s.n_z_g,
            dynamic_pressure_pa=s.dynamic_pressure_pa,
            calibrated_airspeed_m_per_s=s.calibrated_airspeed_m_per_s,
            pitch_trim_norm=s.pitch_trim_norm,
            on_ground=s.on_ground,
            elevator_norm=s.elevator_norm,
            altitude_m=s.altitude_m,
            age_s=max(0.0, now_s - self.latest_at_s),
            stale=h.stale,
            feel_blend=h.blend,
            trim_n_z_g=self.trim.n_z_g if self.trim.n_z_g is not None else math.nan,
        )
        return self._flight_state

    @property
    def flight_state(self) -> FlightState:
        return self._flight_state

    @property
    def sending(self) -> bool:
        """Whether this frame's controls go out: data has arrived and the link is not
        fading (a fading link got its neutral controls once)."""
        return self.latest is not None and not self._fading

    def take_events(self) -> list[LinkEvent]:
        """The events since the last call (oldest first)."""
        out = list(self._events)
        self._events.clear()
        return out

    @property
    def trim_state(self) -> FlightState | None:
        """The measured trimmed condition (``None`` until the data settled)."""
        t = self.trim
        if t.n_z_g is None or self.latest is None:
            return None
        return FlightState(time_s=t.settled_at_s or 0.0, n_z_g=t.n_z_g,
                           dynamic_pressure_pa=self.latest.dynamic_pressure_pa,
                           calibrated_airspeed_m_per_s=self.latest.calibrated_airspeed_m_per_s,
                           pitch_trim_norm=(t.pitch_trim_norm if t.pitch_trim_norm is not None
                                            else math.nan),
                           on_ground=False, trim_n_z_g=t.n_z_g)

    @property
    def packet_rate_hz(self) -> float:
        """Mean rate of good packets from the first to the newest."""
        n = self.counts["packets"]
        if n < 2 or self.first_at_s is None or self.latest_at_s <= self.first_at_s:
            return 0.0
        return (n - 1) / (self.latest_at_s - self.first_at_s)

    def counters(self) -> dict[str, int]:
        """Every counter, the kinds that never happened as 0."""
        out = {k: 0 for k in ("packets", "short", "oversize", "version", "nonfinite",
                              "malformed", "implausible", "restarts", "stale_frames", "fades")}
        out.update({v.value: 0 for v in REJECTS})
        out.update(self.counts)
        return out
