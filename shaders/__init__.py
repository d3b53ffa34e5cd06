"""GLSL sources for the skeleton renderer, loaded as package data."""
