"""Generic engines that know nothing about the wheeled robot.

Online ADP (:mod:`.adp`, critic bases in :mod:`.basis`), the disturbance observer
(:mod:`.observer`), LQR (:mod:`.lqr`), multiple-shooting optimal control and receding-horizon
NMPC (:mod:`.nmpc`), C code generation and its verification (:mod:`.codegen`) and the resumable
Dask sweep (:mod:`.sweep`).  They take CasADi expressions or functions and run callables; they
import only :mod:`wmr_symbolic.core`.
"""
