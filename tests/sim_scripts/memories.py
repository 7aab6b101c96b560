"""List the memories, read the EEPROM's configuration and the deck memory."""

import time

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.mem import MemoryElement
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.utils import uri_helper

uri = uri_helper.uri_from_env(default="radio://0/80/2M/E7E7E7E7E7")

if __name__ == "__main__":
    cflib.crtp.init_drivers()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache="./cache")) as scf:
        cf = scf.cf
        for mem in cf.mem.mems:
            print("mem", mem.id, hex(mem.type), mem.size)
        (eeprom,) = cf.mem.get_mems(MemoryElement.TYPE_I2C)
        got = []
        eeprom.update(lambda m: got.append(m))
        while not got:
            time.sleep(0.05)
        print("eeprom valid", eeprom.valid, eeprom.elements)
        (decks,) = cf.mem.get_mems(MemoryElement.TYPE_DECK_MEMORY)
        queried = []
        decks.query_decks(lambda infos: queried.append(infos))
        while not queried:
            time.sleep(0.05)
        print("decks", len(queried[0]))
        print("bcFlow2", cf.param.get_value("deck.bcFlow2"))
