"""Motion capture: the drone's rigid body streamed to its estimator, and ground truth in the log.

A source (:mod:`~groundstation.mocap.source`) yields frames of rigid-body poses: a real system
through the ``motioncapture`` library (Vicon, Qualisys, OptiTrack, ...; the ``mocap`` extra), or
simulator truth with noise and lag in a dry run (built by the composition layer, so nothing here
knows the simulator). The bridge (:mod:`~groundstation.mocap.bridge`) forwards the drone's pose
through ``radio.extpos`` and turns drone and target poses into the error the camera should
have measured (docs/mocap.md).
"""
