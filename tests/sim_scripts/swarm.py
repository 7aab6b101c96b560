"""Two drones in parallel with cflib's Swarm: take off, move, land."""

import time

import cflib.crtp
from cflib.crazyflie.swarm import CachedCfFactory, Swarm
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

uris = ["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"]


def fly(scf: SyncCrazyflie) -> None:
    hl = scf.cf.high_level_commander
    scf.cf.supervisor.send_arming_request(True)
    time.sleep(0.5)
    hl.takeoff(0.5, 1.5)
    time.sleep(2.0)
    hl.go_to(0.3, 0.0, 0.0, 0.0, 1.5, relative=True)
    time.sleep(2.0)
    hl.land(0.0, 1.5)
    time.sleep(2.0)
    hl.stop()


if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with Swarm(uris, factory=CachedCfFactory(rw_cache="./cache")) as swarm:
        swarm.parallel_safe(fly)
        print("swarm done", len(uris))
