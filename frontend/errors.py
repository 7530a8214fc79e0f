"""The project's exception: every error a user can cause is one of these."""


class AcousticSlamError(ValueError):
    """Bad input to acoustic-slam: the message says what was wrong and what to do.

    The command line turns it into one line on stderr and exit status 2.
    """
