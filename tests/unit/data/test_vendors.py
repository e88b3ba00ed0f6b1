"""Named readers of vendor exports (pdr.data.vendors), on header lines quoted from the vendors'
published files (sources in each test), and a MicroStrain round trip of a shared koroglu walk."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pdr.data.csv_import import STANDARD_G
from pdr.data.io import read_walk
from pdr.data.validate import WalkFormatWarning
from pdr.data.vendors import read_export
from pdr.errors import WalkFormatError

pytestmark = pytest.mark.filterwarnings("ignore::pdr.data.WalkFormatWarning")

# x-io NGIMU: the first lines of https://github.com/xioTechnologies/NGIMU-MATLAB-Import-Logged-
# Data-Example, "My Session/NGIMU-Blue - 0029D0B4/sensors.csv" (at rest, z up).
NGIMU = """\
Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g),Magnetometer X (uT),Magnetometer Y (uT),Magnetometer Z (uT),Barometer (hPa)
0.000000000,-0.1334012,-0.1306627,0.01616004,-0.0273246,0.007855739,1.010469,-0.4640059,-19.16631,-40.76735,1027.018
0.020053287,-0.01172757,0.1130974,0.1377926,-0.004300929,0.01507135,1.026514,-0.4640059,-19.16631,-40.76735,1027.018
0.040106375,-0.01172757,0.6006174,-0.1054725,-0.01942871,0.02339164,0.9722468,-0.4622631,-18.81277,-41.20001,1027.018
0.060159526,0.1099461,0.2349774,0.01616004,-0.01183875,0.007844622,0.9877596,-0.4622631,-18.81277,-41.20001,1027.018
0.080212698,0.2924566,0.6006174,-0.1054725,-0.01183875,0.007844622,0.9877596,-0.05174112,-19.49445,-42.13946,1027.018
"""  # noqa: E501
# x-IMU: the first lines of https://github.com/xioTechnologies/Gait-Tracking-With-x-IMU,
# "Gait Tracking With x-IMU/Datasets/straightLine_CalInertialAndMag.csv" (256 Hz, packets lost).
XIMU = """\
Packet number,Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g),Magnetometer X (G),Magnetometer Y (G),Magnetometer Z (G)
3,-0.0625,-0.25,-0.0625,-0.01513672,0.03076172,0.9711914,0.02685547,0.02587891,-0.3237305
5,-0.0625,-0.25,-0.0625,-0.01513672,0.03076172,0.9711914,0.02685547,0.02587891,-0.3237305
6,-0.0625,0.0625,0,-0.04638672,0.02685547,0.9672852,0.03857422,0.02587891,-0.3222656
8,-0.375,-0.25,-0.375,-0.04638672,0.02294922,0.9790039,0.03857422,0.02587891,-0.3222656
9,-0.0625,0.5625,0.0625,-0.05029297,0.04248047,0.9711914,0.03857422,0.02587891,-0.3222656
"""  # noqa: E501
# x-io gait tracking: the first lines of https://github.com/xioTechnologies/Gait-Tracking,
# short_walk.csv; rows 2 and 3 are an exact duplicate (as exported).
GAIT = """\
Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g)
0,-0.1428319,-0.7708032,-0.2320606,-0.4937814,0.2420433,0.8312204
0.007531643,0.04228127,-0.7108852,-0.1710764,-0.4918555,0.2376524,0.8331317
0.007531643,0.04228127,-0.7108852,-0.1710764,-0.4918555,0.2376524,0.8331317
0.010042191,0.1039857,-0.8307213,-0.2930447,-0.492319,0.2425327,0.8365696
0.012552738,0.1039857,-0.6509671,-0.1100923,-0.4903614,0.2425133,0.8351133
"""  # noqa: E501
# Xsens MT Manager: the header and first row of an export quoted in
# https://github.com/opensim-org/opensim-core, OpenSim/Common/Test/testIMUHelper.cpp (MTw,
# SampleTimeFine empty); column names and units: MTw User Manual data table,
# https://www.manualshelf.com/manual/xsens-technologies/awnddng/user-manual-english/page-45.html
XSENS_HEADER = (
    "PacketCounter\tSampleTimeFine\tYear\tMonth\tDay\tSecond\tUTC_Nano\tUTC_Year\tUTC_Month\t"
    "UTC_Day\tUTC_Hour\tUTC_Minute\tUTC_Second\tUTC_Valid\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\t"
    "Gyr_Z\tMag_X\tMag_Y\tMag_Z\tMat[1][1]\tMat[2][1]\tMat[3][1]\tMat[1][2]\tMat[2][2]\t"
    "Mat[3][2]\tMat[1][3]\tMat[2][3]\tMat[3][3]"
)
XSENS_ROW = (
    "03583" + "\t" * 14 + "3.030769\t5.254238\t-7.714005\t0.005991\t-0.032133\t0.022713\t"
    "-0.045410\t-0.266113\t0.897217\t0.609684\t0.730843\t0.306845\t0.519480\t-0.660808\t"
    "0.541732\t0.598686\t-0.170885\t-0.782543"
)
# MT Manager's "//" comment block: lines as in MT Manager 2022 exports (the version, device and
# settings lines; the update rate line is the one the reader uses).
XSENS_PREAMBLE = """\
// General information:
//  MT Manager version: 2022.2.0
// Device information:
//  ProductCode: MTW2-3A7G6
// Device settings:
//  Filter Profile: human(46.1)
//  Update Rate: 100.0Hz
// Coordinate system: ENU
"""
# MicroStrain SensorConnect: the channel names koroglu's own_data.py reads from its CSVs
# (https://github.com/mtahakoroglu/gait-driven-inertial-navigation-dataset, own_data.py:
# 'Time', 'inertial-6253.76535:scaledAccelX' …; meta.json of shared/data/koroglu_gx5_raw:
# scaledAccel in g, scaledGyro in rad/s, as the MIP data dictionary defines them,
# https://github.com/LORD-MicroStrain/mip_sdk, src/mip/definitions/data_sensor.h).
NODE = "inertial-6253.76535"
# ... and the header line of that repository's data/own/SensorConnectData_1.csv, which holds
# only the estimation filter's outputs (no scaled channels).
SENSORCONNECT_EST = (
    "Time,inertial-6253.76535:estCompensatedAccelX,inertial-6253.76535:estCompensatedAccelX:valid,"
    "inertial-6253.76535:estCompensatedAccelY,inertial-6253.76535:estCompensatedAccelY:valid,"
    "inertial-6253.76535:estCompensatedAccelZ,inertial-6253.76535:estCompensatedAccelZ:valid,"
    "inertial-6253.76535:estAngularRateX,inertial-6253.76535:estAngularRateX:valid,"
    "inertial-6253.76535:estAngularRateY,inertial-6253.76535:estAngularRateY:valid,"
    "inertial-6253.76535:estAngularRateZ,inertial-6253.76535:estAngularRateZ:valid,"
    "inertial-6253.76535:estRoll,inertial-6253.76535:estRoll:valid,"
    "inertial-6253.76535:estPitch,inertial-6253.76535:estPitch:valid,"
    "inertial-6253.76535:estYaw,inertial-6253.76535:estYaw:valid"
)
SENSORCONNECT_EST_ROW = (
    "0,-4.681627274,1,-3.284780979,1,-8.043323517,1,0.011331493,1,0.008964272,1,-0.012657121,1,"
    "0.3776538372039795,1,-0.483007818,1,-0.570278823,1"
)


def rows(text: str) -> pd.DataFrame:
    from io import StringIO

    return pd.read_csv(StringIO(text))


@pytest.mark.parametrize("source", ["xio", "csv"])
def test_xio_ngimu_sensors_csv(tmp_path, source):
    (tmp_path / "sensors.csv").write_text(NGIMU)
    with pytest.warns(WalkFormatWarning, match=r"4 column\(s\) ignored.*'Magnetometer X \(uT\)'"):
        walk = read_export(tmp_path / "sensors.csv", source)
    src = rows(NGIMU)
    np.testing.assert_array_equal(walk.t, src["Time (s)"].to_numpy())
    np.testing.assert_allclose(walk.gyr[0, 0], np.radians([-0.1334012, -0.1306627, 0.01616004]))
    np.testing.assert_allclose(walk.acc[0, 0], STANDARD_G * np.array([-0.0273246, 0.007855739,
                                                                      1.010469]))  # fmt: skip
    assert walk.meta["notes"].startswith("Converted by `pdr convert xio` from sensors.csv")


def test_ximu_packet_numbers_and_rate(tmp_path):
    (tmp_path / "x.csv").write_text(XIMU)
    walk = read_export(tmp_path / "x.csv", "xio", rate=256.0)
    np.testing.assert_allclose(walk.t, np.array([0, 2, 3, 5, 6]) / 256.0)  # gaps kept
    np.testing.assert_allclose(walk.gyr[3, 0], np.radians([-0.375, -0.25, -0.375]))
    with pytest.raises(WalkFormatError, match="no time column.*--rate HZ"):
        read_export(tmp_path / "x.csv", "xio")


def test_xio_exact_duplicate_row_of_a_real_export_is_dropped(tmp_path):
    (tmp_path / "short_walk.csv").write_text(GAIT)
    with pytest.warns(
        WalkFormatWarning, match=r"1 exact duplicate row\(s\) dropped \(first: row 3"
    ):
        walk = read_export(tmp_path / "short_walk.csv", "xio", gyro_unit="deg/s")
    assert walk.n_samples == 4 and walk.t[1] == 0.007531643


def test_xsens_mt_manager_export(tmp_path):
    counter = [3583 + i for i in range(5)]
    body = [XSENS_ROW] + [XSENS_ROW.replace("03583", f"{c:05d}", 1) for c in counter[1:]]
    (tmp_path / "MT_012005D6_031-000_00B421AF.txt").write_text(
        XSENS_PREAMBLE + XSENS_HEADER + "\n" + "\n".join(body) + "\n"
    )
    path = tmp_path / "MT_012005D6_031-000_00B421AF.txt"
    for source in ("xsens", "csv"):
        walk = read_export(path, source)
        np.testing.assert_allclose(walk.t, np.arange(5) / 100.0)  # Update Rate: 100.0Hz
        np.testing.assert_array_equal(walk.acc[0, 0], [3.030769, 5.254238, -7.714005])  # m/s²
        np.testing.assert_array_equal(walk.gyr[0, 0], [0.005991, -0.032133, 0.022713])  # rad/s
        assert "`pdr convert xsens`" in walk.meta["notes"]
        assert "PacketCounter' at 100 Hz" in walk.meta["notes"]


def test_xsens_sample_time_fine_wraps(tmp_path):
    header = "PacketCounter\tSampleTimeFine\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\tGyr_Z"
    stf = [(2**32 - 200 + 100 * i) % 2**32 for i in range(6)]  # 0.1 ms ticks, 100 Hz
    lines = [f"{i}\t{s}\t0.1\t0.2\t9.8\t{0.5 * i}\t0.0\t0.1" for i, s in enumerate(stf)]
    (tmp_path / "x.txt").write_text("// Start Time: Unknown\n" + header + "\n" +
                                    "\n".join(lines) + "\n")  # fmt: skip
    walk = read_export(tmp_path / "x.txt", "xsens")
    np.testing.assert_allclose(walk.t, np.arange(6) / 100.0, atol=1e-12)
    assert "t from 'SampleTimeFine' (100us" in walk.meta["notes"]


def test_microstrain_sensorconnect_with_valid_flags(tmp_path):
    ch = [f"{NODE}:scaled{q}{a}" for q in ("Accel", "Gyro") for a in "XYZ"]
    cols = ["Time"] + [c for name in ch for c in (name, f"{name}:valid")] + [f"{NODE}:roll"]
    data = [
        [i * 0.005]
        + [
            v
            for j in range(6)
            for v in (
                (0.01 if j < 2 else -1.0) if j < 3 else 0.2 * np.sin(i),
                0 if (i, j) == (2, 4) else 1,
            )
        ]
        + [0.0]
        for i in range(8)
    ]
    pd.DataFrame(data, columns=cols).to_csv(tmp_path / "SensorConnectData_9.csv", index=False)
    text = (tmp_path / "SensorConnectData_9.csv").read_text()
    (tmp_path / "started.csv").write_text("FILE_INFO\nDATA_START\n" + text)
    for name in ("SensorConnectData_9.csv", "started.csv"):
        walk = read_export(tmp_path / name, "csv", gyro_unit="rad/s")
        np.testing.assert_allclose(walk.acc[0, 0], [0.01 * STANDARD_G, 0.01 * STANDARD_G,
                                                    -STANDARD_G])  # fmt: skip
        assert np.isnan(walk.gyr[2, 0, 1]) and np.isfinite(walk.gyr[3, 0]).all()  # :valid 0
        assert "`pdr convert microstrain`" in walk.meta["notes"]


def test_vendor_named_but_header_is_not_its_layout(tmp_path):
    (tmp_path / "est.csv").write_text(SENSORCONNECT_EST + "\n" + SENSORCONNECT_EST_ROW + "\n")
    with pytest.raises(WalkFormatError, match=r"est\.csv, row 0: not a microstrain export: the "
                       r"header should have 'NODE:scaledAccelX'"):  # fmt: skip
        read_export(tmp_path / "est.csv", "microstrain")
    (tmp_path / "sensors.csv").write_text(NGIMU)
    with pytest.raises(WalkFormatError, match="not a xsens export.*PacketCounter"):
        read_export(tmp_path / "sensors.csv", "xsens")


def test_microstrain_round_trip_of_a_koroglu_walk(tmp_path, shared_data):
    """A shared koroglu walk written in the SensorConnect layout its meta.json documents
    (Time s; scaledAccel g; scaledGyro rad/s) and converted back: the same arrays, exact up to
    the written precision (full float64 repr; acc through g and back, within 2 ulp)."""
    first = sorted((shared_data / "koroglu_gx5_raw").glob("*/imu.csv"))[0].parent
    walk = read_walk(first)
    assert walk.t[0] == 0.0
    export = {"Time": walk.t}
    for j, a in enumerate("XYZ"):
        export[f"{NODE}:scaledAccel{a}"] = walk.acc[:, 0, j] / STANDARD_G
    for j, a in enumerate("XYZ"):
        export[f"{NODE}:scaledGyro{a}"] = walk.gyr[:, 0, j]
    pd.DataFrame(export).to_csv(tmp_path / "SensorConnectData.csv", index=False)
    back = read_export(tmp_path / "SensorConnectData.csv", "microstrain")
    np.testing.assert_array_equal(back.t, walk.t)
    np.testing.assert_array_equal(back.gyr, walk.gyr)
    np.testing.assert_allclose(back.acc, walk.acc, rtol=4.5e-16, atol=0)
    assert back.array.n_sensors == 1
