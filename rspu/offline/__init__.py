"""The pipeline over recorded frames, as fast as it goes: ``replay.run_replay`` (a video ->
tracks, masks, CPMs) through the one offline loop, rspu.pipeline.offline.process_frames (every
frame through the core, stamped and written as the live service would publish it)."""
