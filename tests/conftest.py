"""Test-wide settings."""

import os

# Rendering tests (and gymnasium's check_env, which opens every declared render mode, "human"
# included) must run on machines without a screen or a sound card, as CI runners are.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
