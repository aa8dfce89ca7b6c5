"""Build the FMUs: ``python build_fmu.py [--layers N] [--well FILE] [--out DIR] [--controllers [--scenario S]]
[--native [--fmi 2|3|both] [--platforms linux64,win64,darwin64]]``.

Writes ``DIR/LayeredInjectionWell.fmu`` (FMI 2.0 co-simulation; default DIR is ``build``); with
``--controllers`` also ``PIDController.fmu``, ``MPCController.fmu``, ``CascadeController.fmu`` and
``FusionController.fmu`` next to it, for the scenario's loops, te and settings (default scenario:
``paper_flow_control``). With ``--native`` the plant is the Python-free C FMU instead:
``DIR/LayeredInjectionWell-native-fmi2.fmu`` and/or ``-fmi3.fmu``, with binaries for the given platforms (win64 and
darwin64 cross-compiled with the ``ziglang`` package) and the C sources; ``--native --controllers`` also writes the
Python-free PID, MPC, cascade and fusion controller FMUs (``PIDController-native-fmi2.fmu``, ``-fmi3.fmu`` and the
clocked ``-fmi3-clocked.fmu`` (Scheduled Execution), ...: a C runtime with the design emitted by the build). The same
is available as ``waterflood build-fmu``.
"""

import sys

from cosim.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-fmu", *sys.argv[1:]]))
