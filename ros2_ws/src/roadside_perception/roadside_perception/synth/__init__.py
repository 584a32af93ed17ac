"""Synthetic four-way intersection: the paper's experiment (five vehicles, four scenarios, five
runs each) seen by a lamppost roadside camera and a UAV, written as run directories.

Modules: ``scene`` (road geometry, ground texture), ``vehicles`` (meshes, fleet), ``paths`` and
``motion`` (lane paths, IDM motion), ``scenarios`` (scenario 1-4 plans), ``camera`` (camera and
lighting), ``background`` (remapped static background), ``renderer`` (frames + visibility
truth), ``topview`` (UAV frames), ``recorder`` (one run directory; DESIGN.md "Synthetic runs").
CLI: ``rp/cli/synth.py``.
"""
