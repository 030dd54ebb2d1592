"""The real-time runner: clocks with absolute deadlines, sensor sources, the loop with
its start-up check and safe stop, the session log written as it goes
(docs/runtime.md).

    runner = Runner(problem, controller, SimulatedStimulator(problem.model.device),
                    SimulatedPlantSource(problem), VirtualClock(), "out/session.jsonl",
                    RunnerSettings(duration_s=60.0))
    result = runner.run()
"""

from emsmpc.runtime.clock import Clock, MonotonicClock, VirtualClock
from emsmpc.runtime.progress import ProgressPrinter
from emsmpc.runtime.runner import (
    LOWERING_STOPS,
    EndPath,
    Runner,
    RunnerSettings,
    SessionResult,
    StartupError,
    StopReason,
)
from emsmpc.runtime.session_log import LOG_NAME, SessionLogWriter
from emsmpc.runtime.sources import (
    ReplaySource,
    SimulatedPlantSource,
    Source,
    UdpSource,
    pack_udp,
    unpack_udp,
)

__all__ = [
    "LOG_NAME",
    "LOWERING_STOPS",
    "Clock",
    "EndPath",
    "MonotonicClock",
    "ProgressPrinter",
    "ReplaySource",
    "Runner",
    "RunnerSettings",
    "SessionLogWriter",
    "SessionResult",
    "SimulatedPlantSource",
    "Source",
    "StartupError",
    "StopReason",
    "UdpSource",
    "VirtualClock",
    "pack_udp",
    "unpack_udp",
]
