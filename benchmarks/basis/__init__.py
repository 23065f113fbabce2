"""Measurements of the CAD shape basis."""
