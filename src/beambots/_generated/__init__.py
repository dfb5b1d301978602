# Generated from spec/safety.toml sha256:1968902fcbac15b1ef05a8975c37e1ca8018b7dee0256df1577577ddeaf2e104 — do not edit
"""Code and documents generated from the safety spec by ``generator/``.

Every file in this folder is generator output (``make generate``); ``make verify``
fails when one drifts from the spec. Nothing is imported here, so importing
``safety_machine`` never pulls in the oracle's dependency.

- ``safety_machine``: the table-driven machine the runtime uses (stdlib only).
- ``safety_oracle``: a python-statemachine twin, for differential tests only.
- ``safety_table.md``, ``safety.mmd``, ``safety.scxml``: the docs' table, the Mermaid
  diagram and a W3C SCXML document of the transitions.
"""
