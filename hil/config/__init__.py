"""Scenario and filter files: frozen dataclasses loaded from TOML and checked at load time."""
