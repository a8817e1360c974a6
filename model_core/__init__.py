"""FlowMDM engine: torch + numpy only, never imports bpy."""
