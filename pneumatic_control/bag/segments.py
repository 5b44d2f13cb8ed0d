"""The recorded measurements of a bag as contiguous, uniformly sampled stretches (for identification).

A recording can have holes (samples lost in transport, a restarted plant) and bad rows (a
non-finite pressure). :func:`measurement_segments` sorts the ``measurement`` samples by stamp,
drops repeated stamps and non-finite rows (counted), and splits the run wherever two stamps are
not one sample period apart (1 %), so every stretch is uniformly sampled. Each stretch becomes an
:class:`~pneumatic_control.core.identify.IdentData`: the measurement of sample ``k + 1`` reports
the voltage held over ``[t_k, t_k+1)``, so ``voltage[k]`` is the next row's ``applied_voltage``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pneumatic_control.bag.reader import Bag
from pneumatic_control.core.identify import IdentData
from pneumatic_control.errors import BagError


@dataclass
class Segments:
    """What :func:`measurement_segments` made of a bag."""

    data: list[IdentData] = field(default_factory=list)
    dt: float = 0.0  #: sample time, s
    measurements: int = 0  #: measurement messages in the bag
    dropped_nonfinite: int = 0
    dropped_repeated: int = 0  #: stamps seen before
    gaps: int = 0  #: places where the stamps jump

    @property
    def samples(self) -> int:
        return sum(len(d) for d in self.data)


def _sample_time(bag: Bag, stamps: np.ndarray) -> float:
    rate = bag.run_info.get("rate_hz")
    if rate:
        try:
            r = float(rate)
        except ValueError:
            raise BagError(f"{bag.path}: run description rate_hz={rate!r} is not a number") from None
        if np.isfinite(r) and r > 0:
            return 1.0 / r
    steps = np.diff(stamps)
    if not len(steps):
        raise BagError(f"{bag.path}: fewer than 2 measurements")
    return float(np.median(steps)) * 1e-9


def measurement_segments(bag: Bag, namespace: str | None = None, *, min_samples: int = 2) -> Segments:
    """The bag's ``measurement`` topic split into contiguous stretches (see the module docstring).

    Args:
        namespace: which namespace (needed only when the bag holds several).
        min_samples: stretches shorter than this are left out.

    Raises:
        BagError: no measurement topic or messages, or an unusable sample rate.
    """
    meas = bag.samples("measurement", namespace)
    if len(meas) < 2:
        raise BagError(f"{bag.path}: {len(meas)} measurement message(s); a run is needed")
    order = np.argsort(meas.stamp_ns, kind="stable")
    stamps = meas.stamp_ns[order]
    names = ("position", "pressure_1", "pressure_2", "applied_voltage")
    rows = np.column_stack([meas.column(n) for n in names])[order]  # by label, not by position
    out = Segments(measurements=len(meas))
    first = np.concatenate([[True], np.diff(stamps) > 0])
    out.dropped_repeated = int(np.sum(~first))
    stamps, rows = stamps[first], rows[first]
    finite = np.all(np.isfinite(rows), axis=1)
    out.dropped_nonfinite = int(np.sum(~finite))
    stamps, rows = stamps[finite], rows[finite]
    out.dt = _sample_time(bag, stamps)
    step = np.diff(stamps) * 1e-9
    breaks = np.nonzero(np.abs(step - out.dt) > 0.01 * out.dt)[0] + 1
    out.gaps = len(breaks)
    for part_rows in np.split(rows, breaks):
        if len(part_rows) < max(2, min_samples):
            continue
        held = np.append(part_rows[1:, 3], 0.0)  # voltage over [t_k, t_k+1) = next applied_voltage
        out.data.append(IdentData(out.dt, part_rows[:, 0], part_rows[:, 1], part_rows[:, 2], held))
    return out
