"""A mocap bridge that sends external positions, then stops (the estimate then drifts)."""

import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crazyflie.syncLogger import SyncLogger
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")


def snapshot(scf: SyncCrazyflie, label: str) -> None:
    conf = LogConfig(name="k", period_in_ms=20)
    for name in ("kalman.stateX", "kalman.stateY", "kalman.varPX", "locSrv.x"):
        conf.add_variable(name)
    with SyncLogger(scf, conf) as logger:
        for _, data, _ in logger:
            print(label, " ".join(f"{k}={v:.4f}" for k, v in data.items()))
            break


if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache="./cache")) as scf:
        cf = scf.cf
        cf.param.set_value("kalman.initialX", 0.3)
        cf.param.set_value("kalman.resetEstimation", 1)
        time.sleep(0.2)
        snapshot(scf, "reset")
        for _ in range(100):  # 2 s of a mocap system seeing the drone at (1.0, 0.5, 0)
            cf.extpos.send_extpos(1.0, 0.5, 0.0)
            time.sleep(0.02)
        snapshot(scf, "fed")
        time.sleep(3.0)
        snapshot(scf, "unfed")
