"""How messages flow: bus, node API, launcher/supervisor, recorder, replay, verification, viewers."""
