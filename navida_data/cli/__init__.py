"""The Typer CLI: wiring only; every command builds a frozen config and calls a stage."""
