"""The pipeline over recorded frames, as fast as it goes: ``loop.process_frames`` (every frame
through the core, stamped and written as the live service would publish it) and
``replay.run_replay`` (a video -> tracks, masks, CPMs)."""
