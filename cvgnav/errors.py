"""Error types shared by the package.

Every error a user can cause (a bad file, a bad option, a file that would be
overwritten) is an :class:`InputError`; the command line turns it into one
line on stderr and exit status 2.
"""


class CvgnavError(Exception):
    """Base class of cvgnav's own errors."""


class InputError(CvgnavError, ValueError):
    """Bad user input: a file, a column, a row or an option.

    The message is one line that names the file, row or column and says what
    is wrong, so that it can be shown to the user as it is.
    """
