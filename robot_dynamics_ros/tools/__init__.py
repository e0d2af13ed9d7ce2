"""Offline tools: the ``robot-dynamics`` CLI, identification front end and the demo."""
