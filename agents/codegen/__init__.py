"""Code generators whose output is checked in beside them (run ``python -m agents.codegen.cbc``)."""
