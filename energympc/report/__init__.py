"""What a run or a study leaves for a person: plots (:mod:`.plots`), the self-contained HTML report
(:mod:`.html`) and the output folders and tables (:mod:`.outputs`).
"""
