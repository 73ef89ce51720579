"""The cell's commands: pyproject.toml ``[project.scripts]`` entry points, each a module with
``main(argv=None) -> int`` that also runs as ``python -m cell.cli.<module>``; ``scripts/*.py`` are thin
wrappers around them (``python scripts/run_cell.py`` runs ``cell-pick``).

    cell-pick             cell.cli.run_cell              scripts/run_cell.py
    cell-experiment       cell.cli.tolerance_experiment  scripts/tolerance_experiment.py
    cell-compare          cell.cli.compare_runs          scripts/compare_runs.py
    cell-replay           cell.cli.replay_run            scripts/replay_run.py
    cell-plot-run         cell.cli.plot_run              scripts/plot_run.py
    cell-build-urdf       cell.cli.build_urdf            scripts/build_urdf.py
    cell-export-rerun     cell.cli.export_rerun          scripts/export_rerun.py  (the code: cell.bench.export_rerun)
    cell-mesh-to-contour  cell.cli.mesh_to_contour       scripts/mesh_to_contour.py

The package itself imports nothing (a command's own imports, e.g. the experiment's thread caps set before
numpy loads, stay in its module). File arguments that name a shipped file by its repository path
(``configs/quick.toml``, ``scenarios/...``, ``data/...``) resolve from any working directory
(:func:`cell.core.resources.resolve`).
"""
