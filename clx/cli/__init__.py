"""The ``clx`` command line (``clx run``, ``resume``, ``report``, ``validate``, ``demo``, ...)."""

from ._main import main as main
