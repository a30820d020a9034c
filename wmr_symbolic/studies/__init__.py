"""What the commands produce: the derivations document, the simulation reports, the comparison
with LQR/NMPC/J*, the C export, the robustness sweep and the speed benchmark.

A study computes with the robot and the engines and writes its artifacts through
:mod:`wmr_symbolic.core.artifacts`; it never imports :mod:`wmr_symbolic.commands`.
"""
