"""Genome evolution: which genome grows the structure I want here?

``vmcbraid evolve run CONFIG --out DIR`` searches the VMC genome with CMA-ES (pycma) for a
configured objective (light, height, reach of a target, spread, or a weighted sum), over one
environment and optional random variants of it. Each candidate genome is judged by growing a
structure with the twin's fast growth evaluator (:mod:`vmcbraid.twin.grow`); evaluations run
on this machine's cores or on a Dask cluster. ``docs/evolve.md`` is the guide.

Modules: :mod:`.config` (the ``vmcbraid.evolve`` file), :mod:`.objectives`, :mod:`.problem`
(one evaluation), :mod:`.executors` (serial, process pool, Dask), :mod:`.run` (the CMA-ES
loop, checkpoints and outputs), :mod:`.check` (replay in the asynchronous twin),
:mod:`.plot` (the evolution figure).
"""
