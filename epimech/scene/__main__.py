"""``python -m epimech.scene > docs/scene.md``: print the scene reference."""

from epimech.scene.schema import schema_markdown

print(schema_markdown())
