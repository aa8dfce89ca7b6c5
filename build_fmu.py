"""Build the plant FMU: ``python build_fmu.py [--layers N] [--well FILE] [--out DIR]``.

Writes ``DIR/LayeredInjectionWell.fmu`` (FMI 2.0 co-simulation; default DIR is ``build``). The same is
available as ``waterflood build-fmu``.
"""

import sys

from cosim.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-fmu", *sys.argv[1:]]))
