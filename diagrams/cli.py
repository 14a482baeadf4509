"""The `wbil` command line: one entry point for every job a user runs."""

from __future__ import annotations

import json
import math
import sys

import typer
from wbil.diagrams.scenario import BuiltinScenarioNames, LoadScenario, ScenarioError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="wbil: teach a JAXON-like humanoid whole-body work in Drake (teleoperation, recording, imitation learning).",
)

DEFAULT_SCENARIO = "stand"


def _Fail(message: str, code: int = 2):
    typer.echo(f"wbil: error: {message}", err=True)
    raise typer.Exit(code)


def _JsonReady(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _JsonReady(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_JsonReady(v) for v in value]
    return value


def _PrintResult(result: dict, as_json: bool):
    if as_json:
        typer.echo(json.dumps(_JsonReady(result)))
        return
    for key, value in result.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        typer.echo(f"{key:>24}: {value}")


def _MakeMeshcat(wanted: bool, html: str | None):
    if not wanted and not html:
        return None
    from pydrake.geometry import StartMeshcat

    meshcat = StartMeshcat()
    typer.echo(f"Meshcat: {meshcat.web_url()}", err=True)
    return meshcat


@app.command()
def sim(
    scenario: str = typer.Option(
        DEFAULT_SCENARIO, help=f"built-in name ({', '.join(BuiltinScenarioNames())}) or a YAML path"
    ),
    duration: float | None = typer.Option(None, help="simulated seconds (default: the scenario's duration_s)"),
    seed: int | None = typer.Option(None, help="override the scenario's randomization seed"),
    meshcat: bool = typer.Option(False, "--meshcat", help="draw the run in Meshcat (prints its URL)"),
    html: str | None = typer.Option(None, help="write a static HTML replay of the run to this path"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Simulate a scenario (default: the robot standing) and report its metrics."""
    try:
        loaded = LoadScenario(scenario)
    except ScenarioError as e:
        _Fail(str(e))
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        _Fail(f"--duration must be a positive number of seconds, got {duration}")
    from wbil.diagrams.simulate import RunSimulation

    viewer = _MakeMeshcat(meshcat, html)
    try:
        result = RunSimulation(
            loaded, duration=duration, meshcat=viewer, html_path=html, seed=seed, progress=not as_json
        )
    except ValueError as e:
        _Fail(f"{loaded.name}: {e}")
    _PrintResult(result, as_json)


@app.command()
def bench(
    push: bool = typer.Option(False, "--push", help="also search the largest survived pelvis pushes (minutes)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Time the components on realistic streams (keys <component>_<what>_ms_p50 / _p95)."""
    from wbil.diagrams.bench import RunBench

    _PrintResult(RunBench(push=push), as_json)


@app.command()
def scenarios():
    """List the built-in scenarios."""
    for name in BuiltinScenarioNames():
        loaded = LoadScenario(name)
        typer.echo(f"{name:>12}  {loaded.description}")


def main():
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("wbil: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
