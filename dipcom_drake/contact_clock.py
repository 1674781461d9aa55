"""The contact clock: how long each arm has been in (or out of) contact, from its F/T readings.

A person grinding or erasing knows how long they have been pressing; a policy that sees two
frames does not. The grinding demonstrators lift the pestle after 7.7-11.5 s of grinding, a
timer that nothing in a two-frame observation encodes, so a deterministic sampler never
reproduces the lifts. This clock is that missing state, computed from the same
wrench readings the policy already gets, so a real robot has it too:

    per arm, 2 values      [ t_contact, t_free ]     [s], each clipped at CLOCK_LIMIT

At every action step the wrist force magnitude |f| is compared with two thresholds, debounced
over DEBOUNCE_STEPS consecutive readings (so one noisy reading does not reset it)::

    free    -> contact   when |f| > ON_FORCE  for DEBOUNCE_STEPS readings in a row
    contact -> free      when |f| < OFF_FORCE for DEBOUNCE_STEPS readings in a row

``t_contact`` is the time since the first of the readings that switched it to contact (0 while
free), ``t_free`` the time since the first of the readings that switched it to free, or since
the episode began (0 while in contact). Step 0 of an episode is free with both at 0.

The same code makes the dataset's series (``contact_clock_series``, used by the sampler on the
recorded wrench rows) and the value at run time (``ContactClock.step``, kept in PolicySystem's
Context state), so the two agree to the bit. A policy saturates it at its config's
``contact_clock_max`` and ``normalize_clock`` maps [0, that] s to [-1, 1] (a fixed scale: no
statistics to fit). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipcom_drake.layout import FORCE, WRENCH_DIM_PER_ARM

CLOCK_DIM_PER_ARM = 2  # t_contact, t_free
CLOCK_LIMIT = 600.0  # [s]; what the clock reports at most (a policy saturates it far lower)
# The policies' default saturation [s] (PolicyConfig.contact_clock_max): below the
# demonstrators' longest press (11.1 s in grinding40.h5; their pauses: at most 4.7 s), so a press
# that has gone on too long reads as one the data knows, one the demonstrators were about to
# end, not as an input never seen in training.
CLOCK_MAX = 10.0
ON_FORCE = 8.0  # [N]; the pestle's weight alone reads about 2 N, a press 10-30 N
OFF_FORCE = 4.0  # [N]
DEBOUNCE_STEPS = 3  # 0.1 s at 30 Hz


@dataclass(frozen=True)
class ContactClock:
    """The clock of one arm (immutable: a new one per step, as Drake's abstract state wants)."""

    in_contact: bool = False
    streak: int = 0  # consecutive readings that disagree with in_contact
    elapsed: float = 0.0  # [s] since the current state began (unclipped)
    streak_elapsed: float = 0.0  # [s] since the first reading of the streak

    def step(self, force: float, dt: float) -> "ContactClock":
        """The clock after one more reading of the wrist force magnitude `force` [N], `dt` [s]
        after the previous one. A non-finite reading counts as neither agreeing nor
        disagreeing (the streak is kept, the time runs on)."""
        force = float(force)
        elapsed = self.elapsed + dt
        streak_elapsed = self.streak_elapsed + dt if self.streak else 0.0
        if not np.isfinite(force):
            return ContactClock(self.in_contact, self.streak, elapsed, streak_elapsed)
        against = force < OFF_FORCE if self.in_contact else force > ON_FORCE
        if not against:
            return ContactClock(self.in_contact, 0, elapsed, 0.0)
        if self.streak + 1 >= DEBOUNCE_STEPS:
            # Switched: the new state began with the first of the streak's readings.
            return ContactClock(not self.in_contact, 0, streak_elapsed, 0.0)
        return ContactClock(self.in_contact, self.streak + 1, elapsed, streak_elapsed)

    @property
    def value(self) -> tuple[float, float]:
        """(t_contact, t_free) [s], clipped at CLOCK_LIMIT."""
        t = min(self.elapsed, CLOCK_LIMIT)
        return (t, 0.0) if self.in_contact else (0.0, t)


def clock_values(clocks) -> np.ndarray:
    """float32 (2 n_arms,): the values of one clock per arm, in arm order."""
    return np.array([v for c in clocks for v in c.value], dtype=np.float32)


def step_clocks(clocks, wrench, dt: float) -> tuple:
    """One clock per arm stepped with the flat wrench vector (6 n_arms) of one action step."""
    wrench = np.asarray(wrench, dtype=float).reshape(-1)
    n = len(clocks)
    if wrench.size != WRENCH_DIM_PER_ARM * n:
        raise ValueError(f"wrench has {wrench.size} values, expected {WRENCH_DIM_PER_ARM * n} "
                         f"for {n} arms")
    d = WRENCH_DIM_PER_ARM
    return tuple(c.step(np.linalg.norm(wrench[d * i:d * (i + 1)][FORCE]), dt)
                 for i, c in enumerate(clocks))


def contact_clock_series(wrench: np.ndarray, dt: float) -> np.ndarray:
    """float32 (T, 2 n_arms): the clock at every step of one episode from its wrench rows
    (T, 6 n_arms), row t including reading t, as PolicySystem computes it at run time."""
    wrench = np.asarray(wrench, dtype=float)
    if wrench.ndim != 2 or wrench.shape[1] % WRENCH_DIM_PER_ARM:
        raise ValueError(f"wrench rows must be (T, 6 n_arms), got {wrench.shape}")
    n = wrench.shape[1] // WRENCH_DIM_PER_ARM
    out = np.zeros((len(wrench), CLOCK_DIM_PER_ARM * n), dtype=np.float32)
    clocks = initial_clocks(n)
    for t, row in enumerate(wrench):
        if t > 0:  # step 0 is the episode's start: free, 0 s
            clocks = step_clocks(clocks, row, dt)
        out[t] = clock_values(clocks)
    return out


def initial_clocks(n_arms: int) -> tuple:
    return tuple(ContactClock() for _ in range(n_arms))


def normalize_clock(values, clock_max: float = CLOCK_MAX):
    """[0, clock_max] s -> [-1, 1] (numpy arrays or torch tensors; clip them first)."""
    return values * (2.0 / clock_max) - 1.0
