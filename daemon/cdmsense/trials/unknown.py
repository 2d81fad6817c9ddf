"""A trial or campaign the store does not have (the API answers 404)."""

from __future__ import annotations


class UnknownTrial(LookupError):
    """No trial with that id (the API answers 404)."""


class UnknownCampaign(LookupError):
    """No campaign with that id (the API answers 404)."""
