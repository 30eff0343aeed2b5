"""Code generators whose output is checked in beside them (run ``python -m fjm_agents.controllers.codegen.cbc``)."""
