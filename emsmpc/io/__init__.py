"""Files in and out: subject files, exercise files (OpenSim .mot/.sto, CSV), IMU
orientation files (OpenSim quaternion .sto), motion files (.mot), EMG recordings (CSV,
.sto/.mot, C3D) and pulse files, results (npz, JSON, CSV, text), plots (PNG, with the
optional matplotlib) and reports.
"""

from emsmpc.io.closed_loop_files import read_trace_npz, trace_summary_text, write_trace
from emsmpc.io.closed_loop_plots import plot_trace
from emsmpc.io.emg_files import (
    EmgRecording,
    emg_summary_text,
    read_emg,
    read_pulses,
    write_emg_csv,
    write_emg_results,
    write_pulses,
)
from emsmpc.io.imu_files import IkRun, ik_from_files, ik_summary_text, write_ik_motion
from emsmpc.io.opensim import detect_knee_sign, load_reference, read_storage
from emsmpc.io.orientation_files import (
    OrientationTable,
    read_orientations,
    write_motion,
    write_orientations,
)
from emsmpc.io.osim_model import write_osim
from emsmpc.io.reachability_report import plot_reachability, reachability_text
from emsmpc.io.solution_files import read_solution_npz, write_solution
from emsmpc.io.solution_plots import plot_solution
from emsmpc.io.subject_files import load_subject, subject_from_mapping
from emsmpc.io.urdf_files import write_urdf

__all__ = [
    "EmgRecording",
    "IkRun",
    "OrientationTable",
    "detect_knee_sign",
    "emg_summary_text",
    "ik_from_files",
    "ik_summary_text",
    "load_reference",
    "load_subject",
    "plot_reachability",
    "plot_solution",
    "plot_trace",
    "reachability_text",
    "read_emg",
    "read_orientations",
    "read_pulses",
    "read_solution_npz",
    "read_storage",
    "read_trace_npz",
    "subject_from_mapping",
    "trace_summary_text",
    "write_emg_csv",
    "write_emg_results",
    "write_ik_motion",
    "write_motion",
    "write_orientations",
    "write_osim",
    "write_pulses",
    "write_solution",
    "write_trace",
    "write_urdf",
]
