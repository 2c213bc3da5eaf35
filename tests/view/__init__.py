"""The viewer: renderer, camera, HUD, keys, playback, offscreen and window runs."""
