"""Errors for bad scene input: they name the file, the prim and the attribute, and print without a traceback."""


class SceneError(Exception):
    """A problem in the user's scene (bad value, missing file, unsupported structure)."""

    def __init__(self, message: str, *, file: str = "", prim: str = "", attribute: str = ""):
        parts = (file, f"prim {prim}" if prim else "", f"attribute {attribute}" if attribute else "")
        where = ", ".join(x for x in parts if x)
        super().__init__(f"{where}: {message}" if where else message)
        self.file, self.prim, self.attribute = file, prim, attribute
