"""pncli: reproduce Takaiwa & Noritsugu's pneumatic compliance display.

Sub-packages, one idea each, data flowing one way (backend -> controller -> backend,
the recorder listening):

- :mod:`pncli.config`      typed, validated parameter and experiment files (TOML)
- :mod:`pncli.kinematics`  Stewart geometry, IK, Newton-Raphson FK, Jacobian (Eq. 2, Eq. 9)
- :mod:`pncli.plant`       the simulated rig: cylinders, chambers, valves, platform, sensors
- :mod:`pncli.backends`    the device interface and its simulated (and serial) backends
- :mod:`pncli.control`     the position control system (Fig. 3)
- :mod:`pncli.recorder`    MCAP records
- :mod:`pncli.experiments` the paper's experiments, each with a fixed lifecycle
- :mod:`pncli.plotting`    figures, made from records
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
