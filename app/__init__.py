"""The clinic service: REST API, session runner, storage and the ``rehab`` CLI.

``app`` holds no physics: every number about the leg comes from :mod:`core`.
"""
