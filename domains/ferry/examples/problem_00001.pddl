(define (problem ferry_1)
  (:domain ferry)
  (:objects
    l1 l2 l3 - location
    c1 c2 c3 c4 c5 c6 c7 c8 - car)
  (:init
    (empty-ferry)
    (at-ferry l3)
    (at c1 l1)
    (at c2 l1)
    (at c3 l3)
    (at c4 l3)
    (at c5 l1)
    (at c6 l3)
    (at c7 l1)
    (at c8 l2))
  (:goal (and (at c1 l1) (at c2 l2) (at c3 l2) (at c4 l1) (at c5 l2) (at c6 l3) (at c7 l1) (at c8 l2)))
)
