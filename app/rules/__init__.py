"""Pure decision logic: the vocabulary, relations to a licence, the alarm-episode rule."""
