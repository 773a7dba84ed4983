"""rspu: roadside processing unit for a pole-mounted fisheye camera at a signalised intersection."""

__version__ = "0.1.0"
