"""What several test modules share: ``net`` (free_port, wait_for), ``video`` (make_video),
``daemon`` (a real ``rspu run`` subprocess: its config, start, stop, metrics scrape, an
independent Zenoh watcher), ``reliability`` (the figures tools/reliability.py renders),
``zenoh_conf``, ``rtsp`` (the real RTSP server, ``rtsp_server.py``), ``netns`` (network
namespaces; ``tunwire.py``, ``netns_vehicle.py``), ``boxes`` (exact 3-D box silhouettes),
``pycrate_cpm`` (an independent ASN.1 decoder)."""
