"""Asset export: one textured, part-labelled vehicle asset per track as .glb and .usd
(docs/design.md#outputs)."""
