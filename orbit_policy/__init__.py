"""orbit_policy: the onboard policy (depends on torch and numpy; the trackers on OpenCV).

* :mod:`orbit_policy.config` - :class:`PolicyConfig`, the architecture;
* :mod:`orbit_policy.nets` - the CNN actor and critic;
* :mod:`orbit_policy.checkpoint` - policy files and training states;
* :mod:`orbit_policy.controller` - the actor as a controller (``orbit eval``, the node);
* :mod:`orbit_policy.export` - ONNX and TorchScript artifacts;
* :mod:`orbit_policy.shot` - the onboard shot-lag estimate (standard library only);
* :mod:`orbit_policy.tracker`, :mod:`orbit_policy.appearance_tracker` - the camera-yaw
  trackers (numpy and OpenCV; the sim turns its camera with them too).

The package imports nothing by itself, so that the simulator can use :mod:`orbit_policy.shot`
without loading torch.
"""
