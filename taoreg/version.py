"""taoreg's version, in one place (setup.cfg reads it; taoreg.__version__ and -version show it)."""
__version__ = "0.1.0"
