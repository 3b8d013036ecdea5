"""``python -m epimech.scene > docs/scene.md``: print the scene reference."""

from epimech.console import emit
from epimech.scene.schema import schema_markdown

emit(schema_markdown())
