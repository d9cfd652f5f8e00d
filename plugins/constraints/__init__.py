"""Constraint plugins."""
