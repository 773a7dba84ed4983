"""V2X: ETSI Collective Perception Messages (TS 103 324 V2.1.1) from the roadside unit's tracks.

``cpm`` encoder, ``rules`` generation rules, ``stream`` both per frame, ``decode`` the vehicle side,
``spec`` the compiled ASN.1 (lazily, once per process), ``bench`` size and encode time.
"""
