"""The report sections: each renders data computed in analysis, verification, bench or study; none decides anything."""
