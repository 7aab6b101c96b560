"""Fly a square with the MotionCommander, then a point with the PositionHlCommander."""

import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.positioning.motion_commander import MotionCommander
from cflib.positioning.position_hl_commander import PositionHlCommander
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")

if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache="./cache")) as scf:
        scf.cf.supervisor.send_arming_request(True)
        time.sleep(0.5)
        with MotionCommander(scf, default_height=0.5) as mc:
            for _ in range(4):
                mc.forward(0.3)
                mc.turn_left(90)
        print("motion commander done")
        time.sleep(1.0)
        with PositionHlCommander(
            scf, default_height=0.5, controller=PositionHlCommander.CONTROLLER_PID
        ) as pc:
            pc.go_to(0.4, 0.2, 0.6)
            print("reached", " ".join(f"{v:.2f}" for v in pc.get_position()))
        print("position commander done")
