# A pending preference query: which of two segments is better? Latched on /preference/pending_query.

uint8 DEFENDER_NONE=0       # pairwise comparison: neither segment is a defender
uint8 DEFENDER_LEFT=1       # the left segment is the defender (already compared before)
uint8 DEFENDER_RIGHT=2      # the right segment is the defender

bool available              # false: nothing to ask yet (not enough segments); the rest is empty
uint64 query_id             # answer with this id; a new id for every query
Segment left                # shown on the left; SubmitPreference.LEFT prefers it
Segment right               # shown on the right; SubmitPreference.RIGHT prefers it
uint8 defender              # DEFENDER_* above
string method               # pairwise, sequential, root or insertion
uint32 session              # reward-update session this query belongs to (from 0)
uint64 confirms_query_id    # not 0: this query asks the pair of that query again (sides swapped) to confirm its held answer
uint64[] ranking            # insertion: the session's ranked list before this answer, best first (segment ids); empty for the other methods
uint32[] ranking_rank       # rank of each entry of `ranking` (0 = best; tied segments share a rank)
uint32 bracket_lo           # insertion: the challenger can still be placed at rank positions bracket_lo..bracket_hi
uint32 bracket_hi           #   (it ranks below every rank < bracket_lo and above every rank >= bracket_hi)
