"""Controllers for N-loop layered injection: PID, MIMO MPC (DMC on OSQP), decoupler, MPC-PID cascade and
output-weighted MPC-PID fusion with its optimal weights. All share the interface of
:class:`controllers.base.Controller`."""
