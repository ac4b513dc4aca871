"""Workflows: what drives the layers below (training recipes, ...)."""
