"""Where things are: the fisheye camera model (pixel <-> ray <-> road point, ``camera``), the local
ENU frame <-> WGS84 (``geo``), and the mask of where vehicles can be (``roi``)."""
