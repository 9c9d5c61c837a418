"""The Typer command-line interface; no physics here."""
