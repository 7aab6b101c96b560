"""Take off on streamed setpoints, then stop streaming: the watchdog locks, the console says so."""

import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")

if __name__ == "__main__":
    cflib.crtp.init_drivers()
    cf = Crazyflie(rw_cache="./cache")
    cf.console.receivedChar.add_callback(lambda text: print("console:", text, end=""))
    with SyncCrazyflie(uri, cf=cf) as scf:
        cf.supervisor.send_arming_request(True)
        time.sleep(0.5)
        # 3 s of setpoints: from the floor the z integrator needs ~2 s to reach hover thrust.
        for _ in range(60):
            cf.commander.send_position_setpoint(0.0, 0.0, 0.15, 0.0)
            time.sleep(0.05)
        cf.commander.send_stop_setpoint()  # from 15 cm: a hard landing, not a crash
        cf.commander.send_notify_setpoint_stop()
        time.sleep(1.0)
        for _ in range(60):
            cf.commander.send_position_setpoint(0.0, 0.0, 0.5, 0.0)
            time.sleep(0.05)
        time.sleep(3.0)  # no setpoints: level-out, then the watchdog locks it
        print("supervisor locked", cf.supervisor.is_locked)
