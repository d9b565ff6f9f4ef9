"""Reporting: point clouds, tables and plots."""
