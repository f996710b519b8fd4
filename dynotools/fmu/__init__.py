"""The driver+vehicle FMU: build it from the C sources in ``fmus/`` (FMI 2.0 or 3.0), run it (or any
FMI 2.0 or 3.0 Co-Simulation FMU with a speed input and output) with FMPy, and drive cycles with it in
closed loop.

- :mod:`dynotools.fmu.build`: compile with gcc and zip into an ``.fmu``; a cached default build.
- :mod:`dynotools.fmu.description`: the one variable list (modelDescription.xml) rendered as the FMI 3.0
  model description and the documentation page.
- :mod:`dynotools.fmu.reference`: the reference result on ECE 15 shipped with the model.
- :mod:`dynotools.fmu.runtime`: :class:`~dynotools.fmu.runtime.FmuModel`, one FMU instance stepped by
  value, and :func:`~dynotools.fmu.runtime.vehicle_parameters`.
- :mod:`dynotools.fmu.simulate`: :func:`~dynotools.fmu.simulate.simulate_cycle`, the closed loop over
  a whole cycle, and the drive-quality report of a simulated run.
"""

#: the communication step of a closed-loop simulation unless told otherwise, s (what every caller defaults to)
COMMUNICATION_STEP_S = 0.01
