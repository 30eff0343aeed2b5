"""Reference policies (RBCFC, CBC, AFCFC) and their building blocks."""

from agents.afcfc import AFCFC
from agents.cbc import CBC
from agents.rbcfc import RBCFC

__all__ = ["RBCFC", "CBC", "AFCFC", "POLICIES", "make_policy"]

POLICIES = {"rbcfc": RBCFC, "cbc": CBC, "afcfc": AFCFC}


def make_policy(name: str, env=None, **kwargs):
    """Build a reference policy by name (``rbcfc``, ``cbc``, ``afcfc``)."""
    if not isinstance(name, str) or name not in POLICIES:
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(POLICIES)}")
    return POLICIES[name](env, **kwargs)
