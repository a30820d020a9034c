"""Generic engines that know nothing about the wheeled robot.

Online ADP (:mod:`.adp`, critic bases in :mod:`.basis`), the disturbance observer
(:mod:`.observer`), LQR (:mod:`.lqr`), multiple-shooting optimal control (:mod:`.nmpc`),
receding-horizon NMPC (:mod:`.rhc`) and its real-time iteration (:mod:`.rti`), C code generation and compilation (:mod:`.codegen`) and its
verification (:mod:`.cverify`) and the resumable
Dask sweep (specification in :mod:`.sweep_spec`, execution in :mod:`.sweep`, summary and
report in :mod:`.sweep_report`).  They take CasADi expressions or functions and run callables; they
import only :mod:`wmr_symbolic.core`.
"""
