"""Write ``imu_export.csv`` and ``imu_export_reference.csv``: a simulated walk as a vendor export.

The walk is ``pdr.sim.simulate_preset("rectangle", duration=35, rate=100, array="single",
seed=2026)``: one foot-mounted IMU (MPU-9250-class noise, the rectangle preset's paper-like
biases) walking laps of a 3.5 m x 1.5 m rectangle. ``imu_export.csv`` is laid out like an x-io
NGIMU ``sensors.csv`` (``Time (s)``, gyroscope in deg/s, accelerometer in g, plus the
magnetometer and barometer columns such an export has, here constant); ``imu_export_reference.csv``
holds the true positions (``t`` s, ``x``, ``y``, ``z`` m of the IMU in the level frame, z up).

Run from the repository root: ``python examples/make_example.py`` (deterministic: the same
files every time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pdr.data.csv_import import STANDARD_G
from pdr.sim import simulate_preset

HERE = Path(__file__).resolve().parent


def main() -> None:
    """Simulate the walk and write both files beside this script."""
    walk = simulate_preset("rectangle", duration=35.0, rate=100.0, array="single", seed=2026)
    gyr = np.degrees(walk.gyr[:, 0])
    acc = walk.acc[:, 0] / STANDARD_G
    export = {"Time (s)": [f"{t:.6f}" for t in walk.t]}
    for name, values, fmt in (("Gyroscope", gyr, "{:.4f}"), ("Accelerometer", acc, "{:.6f}")):
        unit = "deg/s" if name == "Gyroscope" else "g"
        for j, axis in enumerate("XYZ"):
            export[f"{name} {axis} ({unit})"] = [fmt.format(v) for v in values[:, j]]
    for j, axis in enumerate("XYZ"):
        export[f"Magnetometer {axis} (uT)"] = f"{(20.0, 0.0, -40.0)[j]:.1f}"
    export["Barometer (hPa)"] = "1013.25"
    pd.DataFrame(export).to_csv(HERE / "imu_export.csv", index=False)
    ref = {"t": [f"{t:.6f}" for t in walk.t]}
    ref.update({a: [f"{v:.4f}" for v in walk.ref_p[:, j]] for j, a in enumerate("xyz")})
    pd.DataFrame(ref).to_csv(HERE / "imu_export_reference.csv", index=False)


if __name__ == "__main__":
    main()
