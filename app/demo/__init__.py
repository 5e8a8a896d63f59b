"""The demo site: procedural terrain, scripted equipment, a camera simulator."""
