"""Connect, log a few variables, read and write parameters, as a cflib script would."""

import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crazyflie.syncLogger import SyncLogger
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")

if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache="./cache")) as scf:
        cf = scf.cf
        conf = LogConfig(name="est", period_in_ms=50)
        for name in ("kalman.stateZ", "stateEstimate.z", "pm.vbat", "supervisor.info"):
            conf.add_variable(name)
        with SyncLogger(scf, conf) as logger:
            for _, data, _ in logger:
                print("log", " ".join(f"{k}={v:.3f}" for k, v in data.items()))
                break
        print("toc", len(cf.log.toc.toc), "log groups,", len(cf.param.toc.toc), "param groups")
        print("pid_rate.roll_kp", cf.param.get_value("pid_rate.roll_kp"))
        cf.param.set_value("led.bitmask", 0x81)
        time.sleep(0.3)
        print("led.bitmask", cf.param.get_value("led.bitmask"))
        try:
            cf.param.set_value("nosuch.param", 1)
        except KeyError as exc:
            print("unknown param:", exc)
        cf.param.set_value("ring.effect", 10)
        done = []
        cf.param.persistent_store("ring.effect", lambda name, ok: done.append(ok))
        time.sleep(0.5)
        print("stored", done)
