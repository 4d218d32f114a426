"""The simulated glove: the pty emulator and the real CyberGlove driver talking through it.

``SimGlove`` has the driver interface of ``glove.daemon`` (``open``/``poll``/``close``),
so ``handdb glove record --glove sim`` and the benchmarks run exactly the code a
real glove runs, with the emulator's faults and its ground truth on top.
"""

from __future__ import annotations

from .calibration import Calibration
from .cyberglove import CyberGlove
from .emulator import GloveEmulator, PoseSource
from .faults import Faults


class SimGlove:
    """Emulator + driver.

    Parameters
    ----------
    source : pose source of the emulator (``t_ns`` since the emulator start -> angles21 [, extras]).
    n_sensors, protocol, rate_hz : glove and link.
    calibration : the emulated glove's true calibration (default ``Calibration.default``).
    faults : emulator faults.
    driver_kw : extra ``CyberGlove`` arguments.
    """

    def __init__(
        self,
        source: PoseSource | None = None,
        *,
        n_sensors: int = 22,
        protocol: str = "8bit",
        rate_hz: float = 100.0,
        calibration: Calibration | None = None,
        faults: Faults | None = None,
        **driver_kw,
    ) -> None:
        self.calibration = (calibration or Calibration.default(22)).with_sensors(n_sensors)
        self.emulator = GloveEmulator(
            source, n_sensors=n_sensors, calibration=self.calibration, faults=faults
        )
        self.protocol, self.rate_hz, self.driver_kw = protocol, rate_hz, driver_kw
        self.driver: CyberGlove | None = None

    @property
    def raw_max(self) -> int:
        return 254 if self.protocol == "8bit" else 4094

    def open(self):
        self.emulator.start()
        self.driver = CyberGlove(
            str(self.emulator.path), protocol=self.protocol, rate_hz=self.rate_hz, **self.driver_kw
        )
        try:
            return self.driver.open()
        except BaseException:
            self.emulator.stop()
            raise

    def poll(self, timeout_s: float = 0.05):
        return self.driver.poll(timeout_s)

    def drain(self):
        return self.driver.drain() if self.driver is not None else []

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()
        self.emulator.stop()
