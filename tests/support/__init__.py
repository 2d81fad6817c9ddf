"""Helpers shared by the integration, browser and fault tests."""
