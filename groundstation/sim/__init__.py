"""The simulated Crazyflie below cflib: world, firmware, radio link and camera for dry runs.

Public entry points (import the modules; this package imports nothing heavy by itself):

- ``sim.world.SimWorld`` / ``SimGeometry``: the room, the drone and its physics thread;
- ``sim.registry.register_world(world, name) -> "sim://name"``;
- ``sim.driver.install_sim_driver()``: lets cflib open ``sim://`` URIs;
- ``sim.camera.SimCamera``: the FPV camera as a ``video.source.FrameSource``;
- ``sim.settings.SimSettings``: every number, with units (profile section ``[sim]``).

See docs/simulator.md.
"""
