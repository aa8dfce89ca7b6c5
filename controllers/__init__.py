"""Controllers for N-loop layered injection: PID, MIMO MPC (DMC on OSQP), decoupler, MPC-PID cascade and
output-weighted MPC-PID fusion with its optimal weights. All share the interface of
:class:`controllers.base.Controller` (with ``get_state``/``set_state``) and are designed on a
:class:`controllers.model.DesignModel`; running them needs numpy, scipy and osqp only.

The controller FMUs (FMI 2.0 co-simulation, pythonfmu) are :mod:`controllers.fmu_slave` (the slaves),
:mod:`controllers.fmu_variables` (their variables) and :mod:`controllers.fmu_build` (the builder), imported
explicitly."""
