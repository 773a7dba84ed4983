"""Files in and out: the one image lister, the offline frame reader, atomic writes, and where a
background model starts from. No vision, no service logic."""
