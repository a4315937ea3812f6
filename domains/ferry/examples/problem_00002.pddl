(define (problem ferry_2)
  (:domain ferry)
  (:objects
    l1 l2 l3 l4 l5 l6 - location
    c1 - car)
  (:init
    (empty-ferry)
    (at-ferry l1)
    (at c1 l1))
  (:goal (and (at c1 l3)))
)
