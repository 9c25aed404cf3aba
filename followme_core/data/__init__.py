"""Data: recordings in the ``(T, N, 5)`` layout, cutting them into windows, the window cache and
reading numpy files. numpy and the standard library only; what is particular to one data set lives
in its plugin (the FollowMe download in ``followme_plugins.datasets.followme``)."""
