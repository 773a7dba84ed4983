"""ROS 2 over Zenoh without ROS: the unit appears to a vehicle running ``rmw_zenoh_cpp`` (Jazzy)
as one more publisher of ``autoware_perception_msgs/msg/TrackedObjects``.

``idl`` holds the message definitions and their RIHS01 type hashes, ``cdr`` the CDR encoder and
decoder, ``rmw`` what rmw_zenoh puts on the wire besides the payload (key expressions, attachment,
liveliness tokens, GIDs), ``mapping`` turns a ``rspu.tracks/1`` batch into the message and
``publisher`` runs it on a thread of its own beside the tracks.
"""
