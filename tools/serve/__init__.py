"""`canbench serve`: the server, its clients' sessions and the lockstep time grants."""
