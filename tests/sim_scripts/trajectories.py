"""Upload a poly4d and a compressed trajectory, fly both with the high-level commander, then
a spiral."""

import math
import sys
import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.mem import CompressedSegment, CompressedStart, MemoryElement, Poly4D
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")

# 2 s along x from 0 to 0.5 m (7th-order rest-to-rest in t / 2): x(t) = 0.5 * s(t/2)
T = 2.0
coeffs = [0, 0, 0, 0, 35 / T**4, -84 / T**5, 70 / T**6, -20 / T**7]
line = Poly4D(
    T,
    Poly4D.Poly([0.5 * c for c in coeffs]),
    Poly4D.Poly([0.0] * 8),
    Poly4D.Poly([0.0] * 8),
    Poly4D.Poly([0.0] * 8),
)

if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache="./cache")) as scf:
        cf = scf.cf
        track = []
        conf = LogConfig(name="pos", period_in_ms=50)
        for name in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw"):
            conf.add_variable(name)
        conf.data_received_cb.add_callback(lambda t, d, c: track.append(tuple(d.values())))
        cf.log.add_config(conf)
        conf.start()
        (mem,) = cf.mem.get_mems(MemoryElement.TYPE_TRAJ)
        mem.trajectory = [line]
        size = mem.write_data_sync()
        if not size:
            sys.exit("upload failed")
        hl = cf.high_level_commander
        hl.define_trajectory(1, 0, 1)
        mem.trajectory = [
            CompressedStart(0.0, 0.0, 0.0, 0.0),
            CompressedSegment(2.0, [0.0, 0.3, 0.3], [], [], []),
        ]
        offset = 200
        if not mem.write_data_sync(start_addr=offset):
            sys.exit("upload failed")
        hl.define_trajectory(2, offset, 1, type=1)
        cf.supervisor.send_arming_request(True)
        time.sleep(0.5)
        hl.takeoff(0.6, 1.5)
        time.sleep(2.0)
        hl.start_trajectory(1, 1.0, relative_position=True)
        time.sleep(2.5)
        print("after poly4d", " ".join(f"{v:.2f}" for v in track[-1]))
        hl.start_trajectory(2, 1.0, relative_position=True)
        time.sleep(2.5)
        print("after compressed", " ".join(f"{v:.2f}" for v in track[-1]))
        # Half a turn to the left, radius 0.25 m, 0.2 m up, in 3 s.
        hl.spiral(math.pi, 0.25, 0.25, 0.2, 3.0)
        time.sleep(4.5)
        print("after spiral", " ".join(f"{v:.2f}" for v in track[-1]))
        hl.land(0.0, 1.5)
        time.sleep(2.0)
        hl.stop()
        print("landed", " ".join(f"{v:.2f}" for v in track[-1]))
