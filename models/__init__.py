"""MJCF models of jaxloco (package data: ``importlib.resources.files("jaxloco.models")``)."""
