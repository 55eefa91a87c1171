"""The one exception type that the CLI turns into a one-line message and exit code 2."""


class InputError(ValueError):
    """Bad user input: a file that cannot be read, a rig that is not valid, a size that disagrees.

    The message is one line and names the file (when there is one) and the problem.
    """

    def __init__(self, message: str, path: str | None = None):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)
